"""A deliberately naive BVH reader and 4x4-matrix FK, written independently of
mocapfit (plain token walk, explicit axis matrices), to check the real one against."""

import numpy as np


def read_raw(path):
    toks = open(path, "rb").read().decode("utf-8").split()
    names, parents, offsets, channels = [], [], [], []
    ends = []  # (parent, offset)
    stack = []
    i = 0
    last = None
    while toks[i].upper() != "MOTION":
        t = toks[i].upper()
        if t in ("ROOT", "JOINT"):
            names.append(toks[i + 1])
            parents.append(stack[-1] if stack else -1)
            last = len(names) - 1
            i += 2
        elif t == "END":
            ends.append([stack[-1], None])
            last = "end"
            i += 2
        elif t == "{":
            stack.append(last)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            off = [float(x) for x in toks[i + 1:i + 4]]
            if last == "end":
                ends[-1][1] = off
            else:
                offsets.append(off)
            i += 4
        elif t == "CHANNELS":
            n = int(toks[i + 1])
            channels.append(toks[i + 2:i + 2 + n])
            i += 2 + n
        else:
            i += 1
    frames = int(toks[i + 2])
    j = i + 3
    while toks[j].lower() != "time:":
        j += 1
    values = np.array(toks[j + 2:], dtype=float).reshape(frames, -1)
    return names, parents, np.array(offsets), channels, ends, values


def axis_matrix(axis, deg):
    r = np.radians(deg)
    c, s = np.cos(r), np.sin(r)
    m = np.zeros(r.shape + (4, 4))
    m[..., 3, 3] = 1
    a = "XYZ".index(axis)
    b, d = (a + 1) % 3, (a + 2) % 3
    m[..., a, a] = 1
    m[..., b, b] = c
    m[..., d, d] = c
    m[..., b, d] = -s
    m[..., d, b] = s
    return m


def raw_fk(path):
    """World joint positions (F, J, 3) from the raw channels with 4x4 matrices."""
    names, parents, offsets, channels, _, values = read_raw(path)
    F = len(values)
    world = []
    col = 0
    for j in range(len(names)):
        local = np.broadcast_to(np.eye(4), (F, 4, 4)).copy()
        t = np.broadcast_to(offsets[j], (F, 3)).copy()
        rot = np.broadcast_to(np.eye(4), (F, 4, 4)).copy()
        for c in channels[j]:
            v = values[:, col]
            col += 1
            if c.lower().endswith("position"):
                t[:, "XYZ".index(c[0].upper())] = v
            else:
                rot = rot @ axis_matrix(c[0].upper(), v)
        local[:, :3, 3] = t
        local = local @ rot
        world.append(local if parents[j] < 0 else world[parents[j]] @ local)
    return np.stack([w[:, :3, 3] for w in world], axis=1)
