"""The joint hierarchy: names, parents, rest offsets, End Sites, channel layout."""

from dataclasses import dataclass, field, replace

import numpy as np

from .errors import MocapfitError

# The rotation channel layout a joint gets when its source had none (e.g. from USD).
DEFAULT_ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
DEFAULT_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint tree in topological order (every parent before its children).

    names: J joint names, unique.
    parents: (J,) int, -1 for the root (index 0 is the root; one root).
    offsets: (J, 3) rest translation of each joint in its parent's frame (file units).
    end_site_parents: (E,) int, the joint each End Site hangs from.
    end_site_offsets: (E, 3) End Site offsets in that joint's frame.
    channels: per joint, the BVH channel names in file order (format metadata: how to
        write the joint back; ``()`` for a joint without channels).
    """

    names: tuple
    parents: np.ndarray
    offsets: np.ndarray
    end_site_parents: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    end_site_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    channels: tuple = None

    def __post_init__(self):
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "parents", np.asarray(self.parents, dtype=int))
        object.__setattr__(self, "offsets", np.asarray(self.offsets, dtype=float).reshape(-1, 3))
        object.__setattr__(self, "end_site_parents", np.asarray(self.end_site_parents, dtype=int).reshape(-1))
        object.__setattr__(self, "end_site_offsets", np.asarray(self.end_site_offsets, dtype=float).reshape(-1, 3))
        n = len(self.names)
        if self.channels is None:
            chans = tuple(DEFAULT_ROOT_CHANNELS if p < 0 else DEFAULT_CHANNELS for p in self.parents)
            object.__setattr__(self, "channels", chans)
        else:
            object.__setattr__(self, "channels", tuple(tuple(c) for c in self.channels))
        if not (len(self.parents) == len(self.offsets) == len(self.channels) == n):
            raise MocapfitError("skeleton arrays disagree in joint count")
        if n == 0 or self.parents[0] != -1 or np.any(self.parents[1:] >= np.arange(1, n)) or np.any(self.parents[1:] < 0):
            raise MocapfitError("skeleton joints must be in topological order with one root at index 0")
        if len(set(self.names)) != n:
            raise MocapfitError("skeleton joint names must be unique")

    def __repr__(self):
        root = self.names[0] if self.names else "-"
        return f"<Skeleton {self.num_joints} joints (root {root!r}), {len(self.end_site_parents)} End Sites>"

    @property
    def num_joints(self):
        return len(self.names)

    def index(self, name):
        """Index of the joint called ``name``; raises MocapfitError naming it if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise MocapfitError(f"unknown joint '{name}'") from None

    def children(self, j):
        return [int(c) for c in np.flatnonzero(self.parents == j)]

    def chain(self, j):
        """Joint indices from the root down to ``j`` inclusive."""
        out = [j]
        while self.parents[out[-1]] >= 0:
            out.append(int(self.parents[out[-1]]))
        return out[::-1]

    def depths(self):
        """(J,) int: joints on each joint's chain from the root (the root 1), i.e.
        ``len(chain(j))``; by pointer doubling, so O(J log depth) whatever the nesting."""
        jump = self.parents.copy()
        depth = np.ones(self.num_joints, dtype=int)
        live = np.flatnonzero(jump >= 0)
        while live.size:
            # depth[j] counts the joints from j up to (not including) jump[j]
            up = jump[live]
            depth[live] += depth[up]
            jump[live] = jump[up]
            live = live[jump[live] >= 0]
        return depth

    def end_site_of(self, j):
        """Index into the End Site arrays of joint ``j``'s End Site, or None."""
        hits = np.flatnonzero(self.end_site_parents == j)
        return int(hits[0]) if len(hits) else None

    def has_position_channels(self):
        """(J,) bool: joints whose translation is animated (BVH position channels)."""
        return np.array([any(c.endswith("position") for c in ch) for ch in self.channels])

    def rotation_orders(self):
        """Per joint, the rotation axes in channel order, e.g. "ZYX" ("" if none)."""
        return tuple("".join(c[0].upper() for c in ch if c.endswith("rotation")) for ch in self.channels)

    def replace(self, **changes):
        return replace(self, **changes)

    def same_hierarchy(self, other):
        return self.names == other.names and np.array_equal(self.parents, other.parents)
