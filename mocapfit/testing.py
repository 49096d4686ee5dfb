"""Helpers for users' own regression tests (pytest or plain asserts).

    from mocapfit.testing import assert_motion_close

    def test_my_pipeline(tmp_path):
        build_asset(tmp_path / "walk.usda")
        assert_motion_close("golden/walk.bvh", tmp_path / "walk.usda", tolerance=0.01)
"""

from .compare import compare_motions

__all__ = ["assert_motion_close"]


def _as_motion(m, **options):
    if hasattr(m, "world_positions"):
        return m
    # A path: read it with the formats package (imported here only, so the core's
    # computations never depend on file formats).
    from mocapfit.formats import load_motion

    return load_motion(m, **options)


def assert_motion_close(a, b, tolerance=None, *, tolerance_pct=None, mapping=None,
                        check_frame_count=True, check_frame_rate=True):
    """Fail (``AssertionError``) unless motion ``b`` matches reference ``a``.

    a, b: ``Motion`` objects or paths of BVH/USD files.
    tolerance: max joint/End Site distance in a's file units; or tolerance_pct: in percent
        of a's body height; neither: 1 mm when a's units are known, else 0.05 % of its
        body height. mapping: ``{a joint: b joint}`` for differently named skeletons.
    Frame count and frame rate must match unless ``check_frame_count`` /
    ``check_frame_rate`` are False. Returns the ``Comparison`` when it passes.
    """
    ma, mb = _as_motion(a), _as_motion(b)
    c = compare_motions(ma, mb, tolerance=tolerance, tolerance_pct=tolerance_pct, mapping=mapping,
                        check_frame_count=check_frame_count, check_frame_rate=check_frame_rate)
    if not c.within_tolerance:
        worst = sorted(c.joints, key=lambda j: -j["max"])[:3]
        detail = ", ".join(f"{j['joint']} {j['max']:.6g} (frame {j['frame']})" for j in worst)
        raise AssertionError(f"motions differ: {c.summary()}\nworst joints: {detail}")
    return c
