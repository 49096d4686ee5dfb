"""Tags of library clips from their paths (docs/library.md, "Tags").

A clip's path below the indexed folder gives its actions (``walk``, ``run`` -- also for
jog, jogging, sprint --, ``turn``, ``jump``, ...), ``turn-left`` / ``turn-right`` (a turn
with a side word next to it) and style words (``happy``, ``proud``, ...); every word of
the path is kept too, so a sequence may ask for any of them.
"""

import re

# canonical tag -> words that mean it.
ACTIONS = {
    "walk": ("walk", "walks", "walking", "stroll", "strolling", "march", "marching"),
    "run": ("run", "runs", "running", "jog", "jogs", "jogging", "sprint", "sprinting"),
    "turn": ("turn", "turns", "turning", "pivot"),
    "jump": ("jump", "jumps", "jumping", "leap", "leaping"),
    "hop": ("hop", "hops", "hopping"),
    "idle": ("idle", "stand", "standing", "still", "wait", "waiting"),
    "start": ("start", "starts", "starting"),
    "stop": ("stop", "stops", "stopping"),
    "kick": ("kick", "kicks", "kicking"), "punch": ("punch", "punches", "punching"),
    "dance": ("dance", "dances", "dancing"), "sit": ("sit", "sits", "sitting"),
    "crawl": ("crawl", "crawling"), "climb": ("climb", "climbing"), "fall": ("fall", "falls", "falling"),
    "strafe": ("strafe", "strafing", "sidestep"), "backward": ("backward", "backwards", "back"),
    "skip": ("skip", "skipping"), "sneak": ("sneak", "sneaking", "tiptoe"),
}
STYLES = ("happy", "sad", "angry", "proud", "sneaky", "drunk", "old", "zombie", "tired", "fast", "slow",
          "casual", "confident", "feminine", "masculine", "childlike", "injured", "limp", "heavy", "cool",
          "robot", "military", "relaxed", "excited", "scared", "elderly", "stiff", "bouncy", "exaggerated")
DIRECTIONS = {"left": ("left", "l"), "right": ("right", "r")}
MIN_WORD_LETTERS = 2  # shorter words are dropped (but the side letters "l", "r")
SIDE_WORD_REACH = 2  # a side word this many words from "turn" makes turn-left/-right
_CANON = {w: tag for tag, ws in ACTIONS.items() for w in ws}
_CANON.update({s: s for s in STYLES})
_VOCAB = sorted(set(_CANON) | {"left", "right"}, key=len, reverse=True)
_CAMEL = re.compile(r"(?<=[a-z])(?=[A-Z])|(?<=[A-Za-z])(?=[0-9])|(?<=[0-9])(?=[A-Za-z])")


def _segment(token):
    """``token`` split into vocabulary words ("startwalkstop" -> start walk stop), or
    None when it is not made of them."""
    n = len(token)
    best = [None] * (n + 1)
    best[0] = []
    for i in range(n):
        if best[i] is None:
            continue
        for w in _VOCAB:
            if token.startswith(w, i) and best[i + len(w)] is None:
                best[i + len(w)] = best[i] + [w]
    return best[n]


def path_words(label):
    """The words of a path, lower case: split at separators, camelCase and digits, and
    run-together vocabulary words apart ("WalkTurnLeft_02", "startwalkstop")."""
    out = []
    for raw in re.split(r"[^A-Za-z0-9]+", re.sub(r"\.[A-Za-z0-9]+$", "", str(label))):
        for part in _CAMEL.sub(" ", raw).split():
            p = part.lower()
            if p.isdigit() or len(p) < MIN_WORD_LETTERS and p not in ("l", "r"):
                continue
            seg = _segment(p) if p not in _CANON else None
            out += seg if seg and len(seg) > 1 else [p]
    return out


def path_tags(label):
    """(tags, words) of a clip's path: tags are the canonical actions (walk, run, turn,
    jump, ...; jog -> run), ``turn-left``/``turn-right`` (a turn with a side word next
    to it) and style words; words are every word (for matching names the vocabulary
    does not know)."""
    words = path_words(label)
    tags = []
    for i, w in enumerate(words):
        t = _CANON.get(w)
        if t and t not in tags:
            tags.append(t)
        if t == "turn":
            near = words[max(0, i - SIDE_WORD_REACH):i] + words[i + 1:i + 1 + SIDE_WORD_REACH]
            for side, ws in DIRECTIONS.items():
                if any(x in ws for x in near) and f"turn-{side}" not in tags:
                    tags.append(f"turn-{side}")
    return tags, words


def canonical_tag(tag):
    """A requested tag in the index's vocabulary ("jogging" -> "run", "Turn_Left" ->
    "turn-left"); unknown words are kept (matched against path words)."""
    t = re.sub(r"[\s_]+", "-", str(tag).strip().lower())
    if t.startswith("turn-"):
        side = t[5:]
        for s, ws in DIRECTIONS.items():
            if side in ws:
                return f"turn-{s}"
    return _CANON.get(t, t)


def clip_matches(clip, tag):
    """True if ``clip`` (a row dict with "tags" and "words") answers ``tag``."""
    t = canonical_tag(tag)
    return t in clip["tags"] or t in clip["words"] or str(tag).lower() in clip["words"]
