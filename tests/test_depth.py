"""Hierarchy depth: linear work up to validate.MAX_DEPTH levels, one line beyond it.

Before, the body model's topology pass walked each joint's main line and chain anew
(quadratic: ``info`` 30 s at 4000 nested joints); bench/bench_depth.py shows the time
per level now. ``time_limit`` is a hang guard here, not a speed assertion."""

import numpy as np
import pytest
from click.testing import CliRunner

from mocapfit.body import body_of
from mocapfit.cli.main import cli
from mocapfit.errors import InputError
from mocapfit.formats.bvh import parse_bvh
from mocapfit.motion import Motion
from mocapfit.skeleton import Skeleton
from mocapfit.validate import MAX_DEPTH, check_motion

from conftest import time_limit
from test_fuzz_bvh import deep_chain


def test_depths_are_chain_lengths_for_any_tree():
    rng = np.random.default_rng(7)
    for n in (1, 2, 40, 300):
        parents = [-1] + [int(rng.integers(max(0, j - 3), j)) for j in range(1, n)]  # deep-ish random trees
        skel = Skeleton([f"j{i}" for i in range(n)], parents, np.ones((n, 3)))
        assert skel.depths().tolist() == [len(skel.chain(j)) for j in range(n)]


def test_deepest_readable_chain_has_a_body_model_and_deeper_is_one_line(tmp_path):
    with time_limit(60):
        m = parse_bvh(deep_chain(MAX_DEPTH - 1, frames=1))  # MAX_DEPTH levels: read
        assert m.skeleton.depths().max() == MAX_DEPTH
        body = body_of(m.skeleton)  # a pole, no legs: no pelvis, and no quadratic walk to say so
        assert body.roles.get("pelvis") is None
        path = tmp_path / "deep5000.bvh"
        path.write_bytes(deep_chain(5000, frames=1))
        r = CliRunner().invoke(cli, ["info", str(path)])
    # The JOINT opening level MAX_DEPTH + 1 (root line 2, 4 lines a joint) is named.
    line = 2 + 4 * MAX_DEPTH
    assert r.exit_code == 1 and r.stdout == ""
    assert r.stderr == (f"mocapfit: error: {path}:{line}: joints nest more than {MAX_DEPTH} levels deep "
                        "(the most mocapfit reads)\n")


def test_every_reader_is_held_to_the_depth_bound():
    # A reader other than BVH's (USD) ends in check_motion, which refuses the same depth.
    n = MAX_DEPTH + 1
    skel = Skeleton([f"j{i}" for i in range(n)], np.arange(-1, n - 1), np.ones((n, 3)))
    with pytest.raises(InputError) as e:
        check_motion(Motion.rest(skel), "deep.usda")
    assert str(e.value) == (f"deep.usda: joints: joint 'j{n - 1}' nests {n} levels deep, more than the "
                            f"{MAX_DEPTH} mocapfit reads")
