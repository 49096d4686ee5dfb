"""A library that plays what was asked (docs/library.md): tags measured from the motion,
turns by the angle, one style and performer, no replays, skeletons by geometry and
units, queries that say what they did.

One library is built once for the module from the fixtures and re-layouts of them
(tests/relayout.py): the CMU 02 walk and run, the 131 start-walk-stop and start-hop-stop
clips, the walk's gait cycle looped four times and turned progressively to the left (a turning clip, named
without a turn word: its tags come from its motion), the walk renamed into Mixamo's names at 60 fps, a
"tired" copy of the walk (re-timed and noised), and four looped run variants (re-timed
and noised) so that a 30 s run exists without replays."""

import json
from fractions import Fraction

import numpy as np
import pytest
import relayout
from click.testing import CliRunner
from conftest import FIXTURES

from mocapfit import library
from mocapfit.body import body_of
from mocapfit.body.analysis import body_height, up_axis_index
from mocapfit.errors import MocapfitError
from mocapfit.formats import load_motion, save_motion
from mocapfit.ground.contacts import contact_mask, runs
from mocapfit.resample import resample

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
SWS = FIXTURES / "cmu_131_01_startwalkstop_max.bvh"
HOP = FIXTURES / "cmu_131_03_starthopstop_max.bvh"
TURN_RATE = 40.0  # degrees per second of the turning copy of the walk
K = 4  # transitions kept per clip, exit window and tag (the index default)


def walk_cycles(walk, copies):
    """The walk's first gait cycle (from frame 1 to the frame whose pose is nearest frame
    1's, 0.8-1.5 s on) looped ``copies`` times: a long straight walk with near-seamless
    seams (the loops of relayout.looped join at a pose jump)."""
    ft = float(walk.frame_time)
    cand = np.arange(1 + int(0.8 / ft), min(walk.num_frames, 1 + int(1.5 / ft)))
    d = np.abs(walk.rotations[cand, 1:] - walk.rotations[1, 1:]).sum(axis=(1, 2))
    return relayout.looped(walk[: int(cand[np.argmin(d)])], copies)


def make_clips(root):
    walk, run = load_motion(WALK), load_motion(RUN)
    out = {"walk": root / "cmu" / "02_01_walk.bvh", "run": root / "cmu" / "02_03_run.bvh",
           "sws": root / "cmu" / "131_01_startwalkstop.bvh", "hop": root / "cmu" / "131_03_starthopstop.bvh",
           "arc": root / "arcs" / "walk_arc.bvh", "mixamo": root / "mixamo" / "walk_60fps.bvh",
           "tired": root / "tired" / "walk_take2.bvh"}
    for p in out.values():
        p.parent.mkdir(parents=True, exist_ok=True)
    for k, src in (("walk", WALK), ("run", RUN), ("sws", SWS), ("hop", HOP)):
        out[k].write_bytes(src.read_bytes())
    save_motion(relayout.turning(walk_cycles(walk, 4), TURN_RATE, skip=0), out["arc"])
    save_motion(resample(relayout.renamed(walk, "mixamo"), frame_time=Fraction(1, 60)), out["mixamo"])
    save_motion(relayout.retimed(relayout.noised(walk, seed=7), 1.15), out["tired"])
    loops = {"run_loop_a": relayout.looped(run, 6),
             "run_loop_c": relayout.retimed(relayout.looped(relayout.noised(run, seed=1), 6), 1.1),
             "run_loop_d": relayout.retimed(relayout.looped(relayout.noised(run, seed=2), 6), 0.95),
             "run_loop_b": relayout.looped(relayout.noised(run, seed=3), 6)}
    for name, m in loops.items():
        out[name] = root / "runs" / f"{name}.bvh"
        out[name].parent.mkdir(exist_ok=True)
        save_motion(resample(m, frame_time=Fraction(1, 30)), out[name])
    return out


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    from mocapfit.cli.index import motion_files

    root = tmp_path_factory.mktemp("clips")
    paths = make_clips(root)
    db = tmp_path_factory.mktemp("lib") / "lib.sqlite"
    library.build_index(db, motion_files([root]), load_motion, options=library.IndexOptions(k=K))
    with library.Library(db) as lib:
        ids = {k: lib.clip(str(p))["id"] for k, p in paths.items()}
    return {"db": db, "paths": paths, "ids": ids}


def heading_deg(motion):
    """(F,) pelvis heading (the hip line on the floor), degrees, unwrapped,
    counter-clockwise seen from above: measured here from the joints, not by the library."""
    pos = motion.world_positions(include_end_sites=True)
    up = up_axis_index(motion, pos)
    b = body_of(motion.skeleton)
    across = pos[:, b.get("hip", "L")] - pos[:, b.get("hip", "R")]
    # A rotation about +up takes axis up+1 towards axis up+2 (Y up: +Z towards +X).
    x, z = across[:, (up + 2) % 3], across[:, (up + 1) % 3]
    return np.degrees(np.unwrap(np.arctan2(x, z)))


# -- tags from the motion ----------------------------------------------------------------


def test_the_start_walk_stop_clip_is_tagged_start_walk_stop_in_order(built):
    with library.Library(built["db"]) as lib:
        tags = lib.frame_tags(built["ids"]["sws"])
        clip = lib.clip(built["ids"]["sws"])
    walk = max(tags["walk"], key=lambda r: r[1] - r[0])  # the walk, frames
    assert walk[1] - walk[0] > 3 * 120  # seconds of it
    assert all(b <= walk[0] + 120 for a, b in tags["start"])  # the starts end in the walk's first second
    assert all(a >= walk[1] - 120 for a, b in tags["stop"])  # the stops begin in its last
    assert tags["start"][0][0] <= walk[0] + 1 and tags["stop"][-1][1] >= walk[1] - 1
    # Idle before the start and after the stop.
    assert tags["idle"][0][0] == 0 and tags["idle"][-1][1] >= clip["frames"] - 1 - 12  # to the last window
    assert max(b for a, b in tags["start"]) < min(a for a, b in tags["stop"])


def test_the_hop_clip_gets_hop_on_its_flight_frames_only(built):
    hop = load_motion(HOP)
    pos = hop.world_positions(include_end_sites=True)
    up = up_axis_index(hop, pos)
    h = body_height(hop, pos, up)
    b = body_of(hop.skeleton)
    # Flight measured here: no foot planted, over a stretch in which the lowest foot point
    # rises 5 % of the body height (not a sliding foot the detector let go).
    mask, feet, _ = contact_mask(hop, None, up, h, positions=pos)
    low = pos[:, b.foot_points(), up].min(axis=1)
    flight = np.zeros(hop.num_frames, bool)
    for a, z in zip(*runs(~mask.any(axis=1))):
        flight[a:z] = z - a >= 6 and np.ptp(low[a:z]) >= 0.05 * h
    with library.Library(built["db"]) as lib:
        tags = lib.frame_tags(built["ids"]["hop"])
    assert "hop" in tags and "jump" not in tags
    hop_frames = np.zeros(hop.num_frames, bool)
    for a, z in tags["hop"]:
        hop_frames[a:z + 1] = True
    # Every hop frame is within one 0.1 s window of a flight frame, and most are flight.
    near = np.convolve(flight.astype(float), np.ones(13), mode="same") > 0
    assert np.all(near[hop_frames])
    assert flight[hop_frames].mean() > 0.8
    # The long flight (the hop) is tagged; it is the only flight this long.
    s, e = runs(flight)
    long_ = [(a, z) for a, z in zip(s, e) if z - a >= 0.2 * 120]
    assert len(long_) == 1 and hop_frames[long_[0][0]:long_[0][1]].mean() > 0.8


def test_motion_tags_of_walks_runs_and_the_turning_copy(built):
    with library.Library(built["db"]) as lib:
        walk, run, arc = (lib.clip(built["ids"][k]) for k in ("walk", "run", "arc"))
        arc_feat = lib.features([arc["id"]])[arc["id"]]
    own = heading_deg(walk_cycles(load_motion(WALK), 4))  # the walk's own drift, measured here
    assert set(walk["motion_tags"]) == {"walk"} and set(run["motion_tags"]) == {"run"}
    assert walk["tags"] == ["walk"] and arc["tags"] == ["walk"]  # "arc" is a word of its path, no tag
    assert {"walk", "turn-left"} <= set(arc["motion_tags"]) and "turn-right" not in arc["motion_tags"]
    assert arc["motion_tags"]["turn-left"] >= arc["duration"] - 0.6
    # The stored heading turns as the copy was made to.
    turned = np.degrees(arc_feat.heading[-1] - arc_feat.heading[0])
    t = (arc_feat.samples - 1) / 10
    expected = TURN_RATE * t + own[int(round(t * 120))] - own[0]
    assert abs(turned - expected) < 5


def test_list_and_stats_show_the_motion_tags(built):
    r = CliRunner().invoke(_main(), ["library", str(built["db"]), "stats", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["motion_tags"]["run"]["clips"] >= 5  # the run and its four looped variants
    r = CliRunner().invoke(_main(), ["library", str(built["db"]), "list", "--tag", "hop"])
    assert r.exit_code == 0 and "131_03" in r.stdout and "hop 0." in r.stdout
    r = CliRunner().invoke(_main(), ["library", str(built["db"]), "list", "--json"])
    clips = {c["label"]: c for c in json.loads(r.stdout)["clips"]}
    assert clips["cmu/131_03_starthopstop.bvh"]["motion_frames"]["hop"][0][0] > 700
    # stats counts what list shows, tag by tag.
    for tag, v in s["motion_tags"].items():
        having = [c for c in clips.values() if tag in c["motion_tags"]]
        assert v["clips"] == len(having)
        assert v["seconds"] == pytest.approx(sum(c["motion_tags"][tag] for c in having))


def _main():
    from mocapfit.cli.main import cli

    return cli


# -- sequences: turns, amounts, styles, replays ------------------------------------------


def test_a_turn_segment_turns_the_angle_and_walks_stay_straight(built):
    with library.Library(built["db"]) as lib:
        plan = library.plan_sequence(lib, "walk:2s, turn-left:90deg, walk:2s")
    arc = built["ids"]["arc"]
    turn = [p for p in plan.pieces if p["segment"] == 1]
    assert turn and all(p["clip"] == arc for p in turn)
    assert all(p["clip"] != arc for p in plan.pieces if p["segment"] != 1)  # walks never play the turning clip
    assert abs(plan.segments[1]["planned_amount"] - 90) <= 15
    res, rep = library.stitch_plan(plan, load_motion, method="crossfade", compare=False)
    h = heading_deg(res.motion)
    w = int(round(1.0 / float(res.motion.frame_time)))  # a second: about a gait cycle, the sway cancels
    seg = [(sg["out_start"], sg["out_end"]) for sg in rep["segments"]]
    # The turn: the heading after it against the heading before it, each averaged over a
    # second of the straight walks on either side.
    (a, b) = seg[1]
    turned = h[b:b + w].mean() - h[a - w:a].mean()
    assert abs(turned - 90) <= 15, turned
    # Each walk: its last second against its first.
    for a, b in (seg[0], seg[2]):
        assert abs(h[b - w:b].mean() - h[a:a + w].mean()) < 20


def test_a_turn_either_way_costs_the_sum_of_its_terms(tmp_path):
    # A turn without a side, more than one arc turns: an arc to the left, then one to the
    # right (the search adds up each piece's turn, whichever way). The plan's terms are
    # the amounts the search added, so they sum to its cost (they were recomputed, from
    # the net turn, and summed to 1.18 against a cost of 0.06).
    from mocapfit.cli.index import motion_files

    walk = load_motion(WALK)
    for name, rate in (("arc_a", TURN_RATE), ("arc_b", -TURN_RATE)):
        save_motion(relayout.turning(walk_cycles(walk, 4), rate, skip=0), tmp_path / f"{name}.bvh")
    db = tmp_path / "arcs.sqlite"
    library.build_index(db, motion_files([tmp_path]), load_motion, options=library.IndexOptions(k=K))
    plan = library.plan_sequence(db, "turn:200deg")
    turns = [p["turn_deg"] for p in plan.pieces]
    assert len(turns) == 2 and turns[0] * turns[1] < 0, turns  # one piece each way
    assert plan.cost == pytest.approx(sum(plan.terms.values()), rel=1e-12)
    assert plan.terms["junctions"] == plan.junctions[0]["cost"] and plan.terms["duration"] > 0


def test_a_long_run_is_played_by_several_clips_without_replays(built):
    with library.Library(built["db"]) as lib:
        plan = library.plan_sequence(lib, "run:30s")
    assert abs(plan.segments[0]["planned"] - 30) <= plan.segments[0]["tolerance"]
    clips = {p["clip"] for p in plan.pieces}
    assert len(clips) >= 3
    for c in clips:
        spans = sorted((p["start_frame"], p["end_frame"]) for p in plan.pieces if p["clip"] == c)
        assert all(b0 < a1 for (a0, b0), (a1, b1) in zip(spans, spans[1:])), spans  # no frame twice
    # The same request that must loop is one line without --allow-repeat, planned with it.
    with library.Library(built["db"]) as lib:
        with pytest.raises(MocapfitError, match="holds .* --allow-repeat"):
            library.plan_sequence(lib, "run:200s")
        looped = library.plan_sequence(lib, "run:60s", allow_repeat=True)
    assert abs(looped.segments[0]["planned"] - 60) <= looped.segments[0]["tolerance"]


def test_a_request_without_a_style_keeps_one_and_a_style_is_played(built):
    tired = built["ids"]["tired"]
    with library.Library(built["db"]) as lib:
        plain = library.plan_sequence(lib, "walk:2s, run:1s, walk:2s")
        styled = library.plan_sequence(lib, "walk/tired:2s, run:1s")
        forced = library.plan_sequence(lib, "walk:2s, run:1s, walk:2s", weights={"style": 0.0})
    assert all(j["style_change"] is None for j in plain.junctions)
    assert len({p["style"] for p in plain.pieces}) == 1 and tired not in {p["clip"] for p in plain.pieces}
    assert [p["clip"] for p in styled.pieces if p["segment"] == 0] == [tired]
    assert styled.junctions[0]["style_change"] == "tired -> neutral"
    assert plain.terms["style"] == 0 and forced.weights["style"] == 0.0
    assert plain.cost == pytest.approx(sum(plain.terms.values()))


def test_a_walk_that_stops_plays_on_in_its_clip(built):
    sws = built["ids"]["sws"]
    with library.Library(built["db"]) as lib:
        plan = library.plan_sequence(lib, "walk:2s, stop")
        stops = lib.frame_tags(sws)["stop"]
    walk, stop = plan.pieces
    # One clip plays on from its walk into its stop: no junction, the frames contiguous.
    assert walk["clip"] == stop["clip"] == sws and walk["continues"] and not stop["continues"]
    assert plan.junctions == [] and walk["end_frame"] == stop["start_frame"]
    assert abs(plan.segments[0]["planned"] - 2) <= plan.segments[0]["tolerance"]
    assert any(a <= stop["start_frame"] and stop["end_frame"] <= b + 1 for a, b in stops)  # stop frames
    # Stitched with a third segment from another clip: the two as one stretch, one junction.
    with library.Library(built["db"]) as lib:
        plan = library.plan_sequence(lib, "walk:2s, stop, idle")
    res, rep = library.stitch_plan(plan, load_motion, method="crossfade", compare=False)
    assert len(rep["junctions"]) == len(plan.junctions) == len(plan.pieces) - 2
    seg = [(s["out_start"], s["out_end"]) for s in rep["segments"]]
    assert seg[0][0] == 0 and seg[0][1] == seg[1][0] and seg[-1][1] == res.motion.num_frames
    ft = float(res.motion.frame_time)
    assert abs((seg[0][1] - seg[0][0]) * ft - 2.0) < 0.05  # the walk plays its 2 s up to the stop


def test_amounts_in_metres_say_their_units(built):
    with library.Library(built["db"]) as lib:
        plan = library.plan_sequence(lib, "run:5m")
    sg = plan.segments[0]
    assert sg["unit"] == "m" and abs(sg["planned_amount"] - 5) <= sg["tolerance"]
    assert "guessed from the body height" in sg["units"]
    # The metres are the pelvis's path in the guessed unit (CMU's 1/0.45 in).
    assert sum(p["metres"] for p in plan.pieces) == pytest.approx(sg["planned_amount"])
    # Units given: twice the metres per unit, half the seconds.
    with library.Library(built["db"]) as lib:
        given = library.plan_sequence(lib, "run:5m", meters_per_unit=2 * 0.0254 / 0.45)
    assert "as given" in given.segments[0]["units"]
    assert given.segments[0]["planned"] == pytest.approx(sg["planned"] / 2, abs=0.3)


# -- skeletons by geometry and units -----------------------------------------------------


def test_a_cm_and_a_metres_copy_of_one_rig_are_never_blended_raw(tmp_path):
    walk = load_motion(WALK)
    cmu = 0.0254 / 0.45  # metres per CMU unit
    cm, m = relayout.scaled(walk, cmu * 100), relayout.scaled(walk, cmu)
    assert library.skeleton_signature(cm.skeleton) != library.skeleton_signature(m.skeleton)
    assert library.units_class(cm.skeleton) == "cm" and library.units_class(m.skeleton) == "m"
    for name, mo in (("walk_cm.bvh", cm), ("walk_m.bvh", m)):
        save_motion(mo, tmp_path / name)
    db = tmp_path / "lib.sqlite"
    library.build_index(db, [(tmp_path / n, n) for n in ("walk_cm.bvh", "walk_m.bvh")], load_motion)
    with library.Library(db) as lib:
        ids = {c["label"]: c["id"] for c in lib.clips()}
        assert not [t for t in lib.transitions() if t["from_clip"] != t["to_clip"]]
        assert len(lib.stats()["skeletons"]) == 2
        # 4 s of walk needs both 2.9 s clips: refused, never joined.
        with pytest.raises(MocapfitError):
            library.plan_sequence(lib, "walk:4s")
        plan = library.plan_sequence(lib, "walk:4s", allow_repeat=True)
    assert len({p["clip"] for p in plan.pieces}) == 1 and set(ids.values()) >= {plan.pieces[0]["clip"]}
    with pytest.raises(MocapfitError):
        library.conform(cm, m.skeleton)


def test_proportions_beyond_the_tolerance_are_another_skeleton(tmp_path):
    walk = load_motion(WALK)
    skel = walk.skeleton
    b = body_of(skel)
    long_shins = skel.offsets.copy()
    for s in ("L", "R"):
        long_shins[b.get("ankle", s)] *= 1.5  # shins 50 % longer: not one body scaled
    other = skel.replace(offsets=long_shins)
    pa, pb = library.proportions(skel), library.proportions(other)
    assert not library.proportions_match(pa, pb)
    assert library.proportions_match(pa, library.proportions(relayout.scaled(walk, 1.1).skeleton))
    # In a library: one signature, yet no transition between the two bodies.
    save_motion(walk[:200], tmp_path / "walk.bvh")
    save_motion(walk.replace(skeleton=other)[:200], tmp_path / "walk_long_shins.bvh")
    db = tmp_path / "lib.sqlite"
    library.build_index(db, [(tmp_path / n, n) for n in ("walk.bvh", "walk_long_shins.bvh")], load_motion)
    with library.Library(db) as lib:
        assert len({c["signature"] for c in lib.clips()}) == 1
        rows = lib.transitions()
    assert rows and all(t["from_clip"] == t["to_clip"] for t in rows)


# -- queries that say what they did ------------------------------------------------------


def test_unknown_tags_are_one_line_and_rows_are_not_repeated(built):
    runner = CliRunner()
    db = str(built["db"])
    for args in (["transitions", "02_01_walk", "--to", "nosuchtag"], ["transitions", "02_01_walk", "--to", "rnu"],
                 ["list", "--tag", "rnu"]):
        r = runner.invoke(_main(), ["library", db, *args])
        assert r.exit_code == 1 and r.stdout == "" and r.stderr.count("\n") == 1, (args, r.output)
        assert "no clip is tagged" in r.stderr
    assert "did you mean 'run'" in r.stderr
    r = runner.invoke(_main(), ["stitch", "--library", db, "--sequence", "walk:2s, rnu", "--dry-run"])
    assert r.exit_code == 1 and r.stderr.count("\n") == 1 and "did you mean 'run'" in r.stderr
    r = runner.invoke(_main(), ["library", db, "transitions", "02_01_walk", "--to", "run", "--limit", "50", "--json"])
    rows = json.loads(r.stdout)["transitions"]
    keys = [(t["from_frame"], t["to_clip"], t["to_frame"]) for t in rows]
    assert rows and len(keys) == len(set(keys))


def test_the_plan_print_numbers_every_piece(built):
    r = CliRunner().invoke(_main(), ["stitch", "--library", str(built["db"]), "--sequence", "run:30s", "--dry-run",
                                     "--json"])
    assert r.exit_code == 0, r.output
    pieces = json.loads(r.stdout)["sequence"]["plan"]["pieces"]
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("piece ")]
    assert len(pieces) >= 3 and [ln.split()[1] for ln in lines] == [str(i) for i in range(len(pieces))]
    assert sum("plan cost" in ln for ln in r.stderr.splitlines()) == 1


def test_planning_is_bounded(built):
    r = CliRunner().invoke(_main(), ["stitch", "--library", str(built["db"]), "--sequence", "walk:3600s",
                                     "--dry-run"])
    assert r.exit_code == 1 and r.stderr.count("\n") == 1 and "--allow-repeat" in r.stderr
    with library.Library(built["db"]) as lib:
        with pytest.raises(MocapfitError, match="no plan within 50 states"):
            library.plan_sequence(lib, "walk:3600s", allow_repeat=True, max_states=50)
    bad = CliRunner().invoke(_main(), ["stitch", "--library", str(built["db"]), "--sequence", "walk:2s",
                                       "--dry-run", "--weights", "stlye=2"])
    assert bad.exit_code == 1 and bad.stderr.count("\n") == 1 and "stlye" in bad.stderr


def test_amounts_parse():
    segs = library.parse_sequence("walk:3s, turn-left:90deg, walk/happy:10m, run:250cm, turn-right:45°, hop")
    assert [(s.tag, s.style, s.amount, s.unit) for s in segs] == [
        ("walk", None, 3.0, "s"), ("turn-left", None, 90.0, "deg"), ("walk", "happy", 10.0, "m"),
        ("run", None, 2.5, "m"), ("turn-right", None, 45.0, "deg"), ("hop", None, None, None)]
    for bad in ("walk:90deg", "turn-left:90x", "walk/:3s", "walk:4000s", "turn:4000deg"):
        with pytest.raises(MocapfitError):
            library.parse_sequence(bad)


def test_sequences_of_random_text_parse_or_are_one_error():
    rng = np.random.default_rng(23)
    alphabet = list("walkrun-turnleftright/happy:0123456789.smdeg°c ,;\t\n\x00é") + ["deg", "ms", "cm", "m", "s"]
    for _ in range(400):
        text = "".join(rng.choice(alphabet, size=int(rng.integers(0, 30))))
        try:
            segs = library.parse_sequence(text)
        except MocapfitError as e:
            assert "\n" not in str(e) and str(e).startswith("--sequence")
            continue
        for s in segs:  # what parses is within the bounds
            assert s.tag and (s.amount is None or 0 < s.amount <= 10000)
            assert s.unit in (None, "s", "deg", "m")
            assert (s.unit == "deg") <= (library.canonical_tag(s.tag) in ("turn", "turn-left", "turn-right"))
