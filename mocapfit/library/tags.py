"""Tags of library clips from their paths (docs/library.md, "Tags"), and how a clip
answers a requested tag.

A clip's path below the indexed folder gives its actions (``walk``, ``run`` -- also for
jog, jogging, sprint, dash --, ``turn``, ``jump``, ...), ``turn-left`` / ``turn-right`` (a
turn with a side word next to it) and style words (``happy``, ``proud``, ...); every word
of the path is kept too, so a sequence may ask for any of them. What the body does
(walk, run, turn-left, hop, ...) is measured from the motion per frame
(:mod:`mocapfit.library.motion`): for those tags the frames decide, the path only for a
clip without measured frames.
"""

import difflib
import re

from .motion import MOTION_TAGS

# canonical tag -> words that mean it.
ACTIONS = {
    "walk": ("walk", "walks", "walking", "stroll", "strolling", "march", "marching"),
    "run": ("run", "runs", "running", "jog", "jogs", "jogging", "sprint", "sprinting", "dash", "dashes",
            "dashing"),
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


MEASURED = frozenset(MOTION_TAGS) | {"turn"}  # tags the frames decide (library_motion)
SUGGEST_CUTOFF = 0.6  # difflib similarity of the closest known tag worth suggesting


def is_measured(tag):
    """True if ``tag`` (canonical) is decided by the frames, not the path."""
    return tag in MEASURED


def clip_matches(clip, tag):
    """True if ``clip`` (a row dict with "tags", "words" and optionally "motion_tags",
    {tag: seconds} of its frames) answers ``tag``: a measured tag (walk, run, turn-left,
    hop, ...) by its frames when it has any, else by its path."""
    t = canonical_tag(tag)
    motion = clip.get("motion_tags")
    if motion and is_measured(t):
        return (t in motion) if t != "turn" else ("turn-left" in motion or "turn-right" in motion)
    return t in clip["tags"] or t in clip["words"] or str(tag).lower() in clip["words"]


def clip_styles(clip):
    """The style words of a clip's path (a sorted tuple; () for a neutral clip)."""
    return tuple(sorted(t for t in clip["tags"] if t in STYLES))


def known_tags(clips):
    """Sorted tags some clip of ``clips`` (row dicts) answers: path tags and words, the
    measured tags of their frames ("turn" with a side)."""
    out = set()
    for c in clips:
        out.update(c["tags"])
        out.update(c["words"])
        motion = c.get("motion_tags") or {}
        out.update(motion)
        if "turn-left" in motion or "turn-right" in motion:
            out.add("turn")
    return sorted(out)


def unknown_tag_message(tag, known, where):
    """One line: ``where``: no clip answers ``tag``, with the closest of ``known``."""
    close = difflib.get_close_matches(canonical_tag(tag), known, n=1, cutoff=SUGGEST_CUTOFF)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    return f"{where}: no clip is tagged {str(tag)!r}{hint}; the tags are listed by mocapfit library LIB stats"
