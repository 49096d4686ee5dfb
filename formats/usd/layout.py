"""Where the writer puts things in a stage and the reader looks for them: the prim
paths, the customData key and attribute of the channel values, the format version.
One module for both directions, so that the two cannot drift apart."""

ROOT_PATH = "/Character"
SKELETON_PATH = ROOT_PATH + "/Skeleton"
ANIMATION_PATH = SKELETON_PATH + "/Animation"
CUSTOM_KEY = "mocapfit"
VALUES_ATTR = "mocapfit:bvhChannelValues"
# 2: channel values of d-decimal numbers stored as whole-number frame differences
# (customData "channelDecimals"); 1: as the doubles themselves (still read).
FORMAT_VERSION = 2
MAX_DECIMALS = 9
# A stage without metersPerUnit is in centimetres by USD's rules; we write the same.
DEFAULT_METERS_PER_UNIT = 0.01
