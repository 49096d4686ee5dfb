"""A motion library: a transition index over many clips, and sequences planned on it.

Motion graphs (Kovar, Gleicher & Pighin 2002) at library scale, with this project's warp
transitions; docs/library.md is the guide. This module is the public API; each job has
its own module, all pure numpy/scipy and the standard library's ``sqlite3`` (a
database, not a motion file format: the core still reads no mocap files itself):

- ``library.tags``: tags and words of a clip's path (:func:`path_tags`,
  :func:`canonical_tag`, :func:`clip_matches`, :func:`known_tags`);
- ``library.motion``: tags of a clip's frames measured from the body, per 0.1 s window
  (``MOTION_TAGS``: idle, walk, run, turn-left, turn-right, hop, jump, start, stop,
  crouch, kneel, crawl; :func:`motion_tracks`, :func:`tag_runs`);
- ``library.features``: per clip, at ``FEATURE_RATE`` (10 Hz) from its first frame after
  any calibration pose, the body's joints in a canonical frame (Y up, floor at 0,
  lengths in body heights) with their velocities, and a heading-invariant pose vector
  per window of ``WINDOW_SAMPLES`` samples (:func:`clip_features`); the skeleton
  signature that says which clips are compatible (:func:`skeleton_signature`: structure,
  handedness, units class) and the body proportions compared within it
  (:func:`proportions`, :func:`proportions_match`);
- ``library.candidates``: per signature and per tag, a ``scipy.spatial.cKDTree`` over
  the entry windows finds each window's nearest entries, scored with the stitch's own
  cost (:func:`search_transitions`: columns, in chunks, :class:`SearchOptions`;
  :func:`find_transitions`, :func:`window_costs`);
- ``library.store``: the SQLite file, ``SCHEMA`` (its documentation) and
  ``SCHEMA_VERSION``, and :class:`Library`, its reader;
- ``library.index``: :func:`build_index` (:class:`IndexOptions`), incremental, one transaction; reading files
  is the caller's (``read(path) -> Motion``, run by the caller's ``map``);
- ``library.sequence``: "walk:3s, turn-left:90deg, walk/happy:10m" -> [SequenceEntry]
  (:func:`parse_sequence`);
- ``library.plan``: a sequence -> a lowest-cost path through the index, its frames
  carrying their tags, in one style and by one performer where possible, no frame
  played twice (:func:`plan_sequence`, :class:`Weights`);
- ``library.stitch``: one ``stitch.stitch`` call joins the plan's pieces, each junction
  re-searched by the stitch within ``refine_seconds`` of the planned frames
  (:func:`stitch_plan`).

Times are seconds; "file frames" are 0-based frames of a clip at its own rate.
"""

from mocapfit.errors import MocapfitError

from .candidates import (
           PCA_DIMS,
           TREE_EPS,
           Candidate,
           Kept,
           SearchOptions,
           find_transitions,
           search_transitions,
           window_costs,
)
from .features import (
           FEATURE_RATE,
           PROPORTION_TOLERANCE,
           SIGNATURE_ROLES,
           SIGNATURE_SIDED,
           VELOCITY_SECONDS,
           WINDOW_SAMPLES,
           ClipFeatures,
           clip_features,
           conform,
           proportions,
           proportions_match,
           skeleton_signature,
           units_class,
)
from .index import IndexOptions, IndexReport, build_index, read_clip
from .motion import MOTION_TAGS, motion_tracks, tag_runs, tag_samples
from .plan import Plan, Weights, plan_sequence
from .sequence import SequenceEntry, parse_sequence
from .store import SCHEMA, SCHEMA_VERSION, Library, file_hash
from .tags import (
           ACTIONS,
           DIRECTIONS,
           STYLES,
           canonical_tag,
           clip_matches,
           clip_styles,
           known_tags,
           path_tags,
           path_words,
)

__all__ = ["ACTIONS", "DIRECTIONS", "FEATURE_RATE", "MOTION_TAGS", "PCA_DIMS", "PROPORTION_TOLERANCE", "SCHEMA",
           "SCHEMA_VERSION", "SIGNATURE_ROLES", "SIGNATURE_SIDED", "STYLES", "TREE_EPS", "VELOCITY_SECONDS",
           "WINDOW_SAMPLES", "Candidate", "ClipFeatures", "IndexOptions", "IndexReport", "Kept", "Library",
           "MocapfitError", "Plan", "SearchOptions", "SequenceEntry", "Weights", "build_index", "canonical_tag", "clip_features", "clip_matches", "clip_styles",
           "conform", "file_hash", "find_transitions", "known_tags", "motion_tracks", "parse_sequence", "path_tags",
           "path_words", "plan_sequence", "proportions", "proportions_match", "read_clip", "search_transitions",
           "skeleton_signature", "stitch_plan", "tag_runs", "tag_samples", "units_class", "window_costs"]


from mocapfit import lazy_names

# The names other packages import from this one, each loaded from its module when first
# asked for (so importing one module of the family does not import the rest).
__getattr__ = lazy_names(__name__, {
    "LOCK_TIMEOUT": "store",
    "indexed_reader": "store",
    "stitch_plan": "stitch",
})
