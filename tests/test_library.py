"""The library: index, incremental re-index, queries, sequences (docs/library.md).

One library is built in a temporary folder from the fixtures and their re-layouts: the
CMU 02 walk and run, a copy of the walk renamed into Mixamo's names and resampled to
60 fps, a copy of the run resampled to 30 fps, the Eyes Japan clip (another skeleton)
named as a walk, and a truncated walk that cannot be read."""

import json
import os
import shutil
import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest
import relayout
from conftest import FIXTURES

from mocapfit import library
from mocapfit.formats import load_motion, save_motion
from mocapfit.resample import resample
from test_stitch import transition_measures

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
OTHER = FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh"


def make_corpus(root):
    """The clips above under ``root``; returns {name: path}."""
    paths = {"walk": root / "cmu" / "02_01_walk.bvh", "run": root / "cmu" / "02_03_run.bvh",
             "walk_mixamo": root / "mixamo" / "proud_walk_60fps.bvh", "run_30": root / "cmu30" / "jog_30fps.bvh",
             "other": root / "eyesjapan" / "walk_sample.bvh", "corrupt": root / "broken" / "walk_truncated.bvh"}
    for p in paths.values():
        p.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(WALK, paths["walk"])
    shutil.copy(RUN, paths["run"])
    walk = load_motion(WALK)
    save_motion(resample(relayout.renamed(walk, "mixamo"), frame_time=Fraction(1, 60)), paths["walk_mixamo"])
    save_motion(resample(load_motion(RUN), frame_time=Fraction(1, 30)), paths["run_30"])
    shutil.copy(OTHER, paths["other"])
    data = WALK.read_bytes()
    paths["corrupt"].write_bytes(data[: len(data) // 2])
    return paths


def index(root, db, **kw):
    from mocapfit.cli.index import motion_files

    return library.build_index(db, motion_files([root]), load_motion, **kw)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("clips")
    paths = make_corpus(root)
    db = tmp_path_factory.mktemp("lib") / "lib.sqlite"
    messages = []
    rep = index(root, db, on_file=lambda status, path, msg: messages.append((status, path, msg)))
    return {"root": root, "paths": paths, "db": db, "report": rep, "messages": messages}


def by_path(lib):
    return {c["path"]: c for c in lib.clips()}


def test_index_holds_clips_tags_and_skeletons(built):
    rep, paths = built["report"], built["paths"]
    assert rep.clips == 5 and len(rep.read) == 5 and rep.unchanged == 0
    with library.Library(built["db"]) as lib:
        clips = by_path(lib)
        walk, mix = clips[str(paths["walk"])], clips[str(paths["walk_mixamo"])]
        run, run30 = clips[str(paths["run"])], clips[str(paths["run_30"])]
        other = clips[str(paths["other"])]
        assert walk["tags"] == ["walk"] and run["tags"] == ["run"] and run30["tags"] == ["run"]  # jog -> run
        assert "proud" in mix["tags"] and "walk" in mix["tags"]
        # Renamed and resampled copies keep the body's signature; Eyes Japan's differs.
        assert walk["signature"] == mix["signature"] == run["signature"] == run30["signature"]
        assert other["signature"] != walk["signature"]
        assert (walk["frames"], walk["fps"], walk["first_frame"]) == (344, 120.0, 1)  # the T-pose frame skipped
        assert mix["fps"] == 60.0 and run30["fps"] == 30.0
        assert abs(walk["duration"] - 343 / 120) < 1e-4
        assert walk["hash"] == library.file_hash(paths["walk"])
        s = lib.stats()
        assert s["clips"] == 5 and s["schema_version"] == library.SCHEMA_VERSION
        assert [x["path"] for x in s["skipped"]] == [str(paths["corrupt"])]
        # The index's report reads the counts alone: the same values as stats.
        counts = lib.counts()
        assert counts == {k: s[k] for k in counts} and len(counts) == 7


def test_a_clip_on_another_skeleton_is_never_joined(built):
    with library.Library(built["db"]) as lib:
        sig = {c["id"]: c["signature"] for c in lib.clips()}
        rows = lib.transitions()
        assert rows and all(sig[t["from_clip"]] == sig[t["to_clip"]] for t in rows)
        other = lib.clip("walk_sample")
        walks = lib.clips(tag="walk")
        assert other["id"] in [c["id"] for c in walks]  # tagged walk, yet
        assert all(t["to_clip"] == other["id"] for t in lib.transitions(other["id"]))
        assert not [t for t in rows if t["to_clip"] == other["id"] and t["from_clip"] != other["id"]]


def test_the_index_finds_the_junction_stitch_picks(built):
    from mocapfit.stitch.stitcher import stitch

    walk, run = load_motion(WALK), load_motion(RUN)
    # The transition search is the same for either method; crossfade skips the fit.
    res = stitch([walk, run], trim_start=1, method="crossfade", compare=False)
    t = res.transitions[0]
    ft = float(walk.frame_time)
    a_time, b_time = t.a_frame * ft, t.b_frame * ft
    # Where stitch looked: A's last 1.5 s before the blend, B's first 1.5 s.
    a_lo = (walk.num_frames - 30 - 180) * ft
    with library.Library(built["db"]) as lib:
        rows = [r for r in lib.transitions(lib.clip(str(built["paths"]["walk"]))["id"])
                if r["to"] == "cmu/02_03_run.bvh" and r["from_time"] >= a_lo and r["to_time"] <= 1.5]
    best = min(rows, key=lambda r: r["cost"])
    assert abs(best["from_time"] - a_time) <= 0.1 and abs(best["to_time"] - b_time) <= 0.1
    # Its cost is the stitch's pose match (rms in body heights) up to the 10 Hz windows.
    assert abs(best["cost"] - t.match_rms_pct_height / 100) < 0.03


def test_reindex_reads_only_the_changed_file_and_drops_vanished_ones(built, tmp_path):
    root = tmp_path / "clips"
    shutil.copytree(built["root"], root)
    db = tmp_path / "lib.sqlite"
    first = index(root, db)
    with library.Library(db) as lib:
        before = {c["path"]: c for c in lib.clips()}
        stamps = dict(lib.db.execute("SELECT path, indexed_at FROM clips"))
    again = index(root, db)
    assert again.read == [] and again.unchanged == 5 and again.transitions == first.transitions
    changed = root / "cmu30" / "jog_30fps.bvh"
    save_motion(resample(load_motion(RUN), frame_time=Fraction(1, 24)), changed)
    os.utime(root / "cmu" / "02_01_walk.bvh")  # touched, same bytes: not read again
    gone = root / "mixamo" / "proud_walk_60fps.bvh"
    gone.unlink()
    rep = index(root, db)
    assert rep.read == [str(changed)] and rep.removed == [str(gone)] and rep.unchanged == 3
    with library.Library(db) as lib:
        after = {c["path"]: c for c in lib.clips()}
        stamps2 = dict(lib.db.execute("SELECT path, indexed_at FROM clips"))
        assert set(after) == set(before) - {str(gone)}
        assert after[str(changed)]["fps"] == 24.0 and after[str(changed)]["id"] == before[str(changed)]["id"]
        assert all(stamps2[p] == stamps[p] for p in after if p != str(changed))
        ids = {c["id"] for c in after.values()}
        assert all(t["from_clip"] in ids and t["to_clip"] in ids for t in lib.transitions())


def test_a_corrupt_file_is_one_log_line_and_the_index_goes_on(built, tmp_path):
    db = tmp_path / "lib.sqlite"
    r = subprocess.run([sys.executable, "-m", "mocapfit", "index", built["root"], "-o", db, "--jobs", "2", "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    bad = str(built["paths"]["corrupt"])
    lines = [ln for ln in r.stderr.splitlines() if bad in ln]
    assert len(lines) == 1 and lines[0].startswith(f"skipped {bad}")
    rep = json.loads(r.stdout)
    assert rep["clips"] == 5 and [s["path"] for s in rep["skipped"]] == [bad]
    # Unchanged, it is not read again, and still said once.
    r2 = subprocess.run([sys.executable, "-m", "mocapfit", "index", built["root"], "-o", db], capture_output=True,
                        text=True)
    assert r2.returncode == 0 and len([ln for ln in r2.stderr.splitlines() if bad in ln]) == 1
    listed = json.loads(subprocess.run([sys.executable, "-m", "mocapfit", "library", db, "transitions",
                                        "02_01_walk", "--to", "run", "--json"], capture_output=True,
                                       text=True, check=True).stdout)
    assert listed["transitions"] and all("run" in t["to"] or "jog" in t["to"] for t in listed["transitions"])


def test_a_sequence_is_played_in_order_and_every_junction_passes_the_stitch_checks(built):
    with library.Library(built["db"]) as lib:
        plan = library.plan_sequence(lib, "walk:2s, run:1s, walk")
        tags = {c["id"]: c["tags"] for c in lib.clips()}
    assert [s["tag"] for s in plan.segments] == ["walk", "run", "walk"]
    assert [p["segment"] for p in plan.pieces] == sorted(p["segment"] for p in plan.pieces)
    for p in plan.pieces:
        assert p["tag"] in tags[p["clip"]]
        assert "eyesjapan" not in p["path"]
    res, rep = library.stitch_plan(plan, load_motion)
    for s in rep["segments"]:
        if s["requested"]:
            assert abs(s["output_seconds"] - s["requested"]) <= s["tolerance"]
    assert len(rep["junctions"]) == len(plan.pieces) - 1 >= 2
    for j in rep["junctions"]:
        assert j["acceleration_ratio"] <= 1.5, j
        assert j["plants_held"] and j["constraints"] > 0, j
        # The stitch re-found each junction within refine_seconds of the plan.
        assert abs(j["from_frame"] - j["planned_from_frame"]) <= 0.11 * 120 + 1
    assert res.metrics["output"]["acceleration_ratio"] <= 1.5
    assert res.motion.num_frames == rep["frames"]
    # Each junction's measures are its transition's, split at the midpoints between them:
    # the same bits as computing them from the output afterwards.
    for j, t, (peak, n, err) in zip(rep["junctions"], res.transitions, transition_measures(res), strict=True):
        assert (j["peak_acceleration"], j["constraints"], j["max_constraint_error"]) == (peak, n, err)
        assert {k: j[k] for k in t.measures.to_dict()} == t.measures.to_dict()
    assert sum(j["constraints"] for j in rep["junctions"]) == len(res.constraints)


def test_stitch_dry_run_prints_the_plan(built):
    r = subprocess.run([sys.executable, "-m", "mocapfit", "stitch", "--library", built["db"], "--sequence",
                        "walk:2s, run:1s", "--dry-run", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    plan = json.loads(r.stdout)["sequence"]["plan"]
    assert [p["tag"] for p in plan["pieces"]] == ["walk", "run"] and len(plan["junctions"]) == 1
    assert "piece 0 [walk]" in r.stderr
    bad = subprocess.run([sys.executable, "-m", "mocapfit", "stitch", "--library", built["db"], "--sequence",
                          "walk:2s, moonwalk", "--dry-run"], capture_output=True, text=True)
    assert bad.returncode == 1 and bad.stderr.count("\n") == 1 and "moonwalk" in bad.stderr


def test_tags_and_sequences_parse():
    assert library.path_tags("Walks/WalkTurnLeft_02.bvh")[0] == ["walk", "turn", "turn-left"]
    assert library.path_tags("cmu_131_01_startwalkstop_max.bvh")[0] == ["start", "walk", "stop"]
    assert library.path_tags("happy/jogging_fast.bvh")[0] == ["happy", "run", "fast"]
    assert library.canonical_tag("Turn_Left") == "turn-left" and library.canonical_tag("jog") == "run"
    segs = library.parse_sequence("walk:3s, run:2, turn-left, walk:500ms")
    assert [(s.tag, s.seconds) for s in segs] == [("walk", 3.0), ("run", 2.0), ("turn-left", None), ("walk", 0.5)]
    for bad in ("", "walk:3x", "walk,,run", ":3s", "walk:0s"):
        with pytest.raises(library.MocapfitError):
            library.parse_sequence(bad)


def test_features_are_invariant_to_renaming_and_resampling():
    walk = load_motion(WALK)
    a = library.clip_features(walk)
    renamed = library.clip_features(relayout.renamed(walk, "unreal"))
    assert renamed.signature == a.signature
    assert np.array_equal(renamed.positions, a.positions) and np.array_equal(renamed.pose, a.pose)
    b = library.clip_features(resample(walk, frame_time=Fraction(1, 30)))
    assert b.signature == a.signature and b.samples == a.samples and b.first == 1
    # The 30 fps copy's samples start one 30 fps frame in (its T-pose frame), 0.025 s
    # after the original's: to first order, the original moved on by its velocities.
    d = float(b.sample_time(0) - a.sample_time(0))
    assert abs(d - 0.025) < 1e-6
    assert np.abs(a.positions + d * a.velocities - b.positions).max() < 0.02


def test_a_batch_plan_stitches_a_sequence_from_the_library(built, tmp_path):
    shutil.copy(built["db"], tmp_path / "lib.sqlite")
    plan = {"jobs": [{"type": "stitch", "library": "lib.sqlite", "sequence": "walk:2s, run:1s",
                      "output": "out/seq.bvh", "report": "out/seq.json"}]}
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    r = subprocess.run([sys.executable, "-m", "mocapfit", "batch", tmp_path / "plan.json", "--jobs", "1", "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    line = json.loads(r.stdout.splitlines()[0])
    assert line["status"] == "ok" and line["id"] == "stitch:lib.sqlite[walk:2s, run:1s]"
    rep = json.loads((tmp_path / "out" / "seq.json").read_text())
    assert [p["tag"] for p in rep["sequence"]["pieces"]] == ["walk", "run"]
    assert load_motion(tmp_path / "out" / "seq.bvh").num_frames == rep["frames"]


def test_a_mirrored_copy_with_unswapped_names_is_another_skeleton():
    walk = load_motion(WALK)
    skel = walk.skeleton
    flip = np.array([-1.0, 1.0, 1.0])
    mirror = walk.replace(skeleton=skel.replace(offsets=skel.offsets * flip, end_site_offsets=skel.end_site_offsets * flip),
                          translations=walk.translations * flip, rotations=walk.rotations * [1.0, -1.0, -1.0, 1.0],
                          euler_hint=None)
    # Its "left" leg is on the right: joining it to the original would swap the feet.
    assert library.skeleton_signature(mirror.skeleton) != library.skeleton_signature(skel)
    assert library.skeleton_signature(relayout.renamed(mirror, "mixamo").skeleton) == \
        library.skeleton_signature(mirror.skeleton)


def test_the_library_api_loads_the_stitch_only_for_stitch_plan():
    # mocapfit.library re-exports its modules' API; stitch_plan (the stitch, the fitter,
    # scipy.sparse) loads on first use, so `mocapfit library list` and the index's
    # workers never import them.
    code = ("import sys; from mocapfit import library; "
            "print(int('mocapfit.stitch.stitcher' in sys.modules), int('scipy.sparse' in sys.modules)); "
            "from mocapfit.library import stitch_plan; import mocapfit.library.stitch as library_stitch; "
            "print(int(stitch_plan is library_stitch.stitch_plan), int('mocapfit.stitch.stitcher' in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.split() == ["0", "0", "1", "1"]
    from mocapfit.library import candidates as library_candidates
    from mocapfit.library import plan as library_plan
    from mocapfit.library import store as library_store

    assert library.Library is library_store.Library and library.plan_sequence is library_plan.plan_sequence
    assert library.find_transitions is library_candidates.find_transitions
    assert set(library.__all__) <= set(dir(library)) | {"stitch_plan"}


def _signature_features(db):
    """({clip id: ClipFeatures}, {clip id: tags}) of the library's largest signature."""
    with library.Library(db) as lib:
        clips = lib.clips()
        sigs = [c["signature"] for c in clips if not c["note"]]
        sig = max(set(sigs), key=sigs.count)
        ids = [c["id"] for c in clips if c["signature"] == sig]
        return lib.features(ids), {c["id"]: c["tags"] for c in clips if c["id"] in ids}


def test_kept_costs_are_the_stitch_cost_of_each_pair(built):
    # The search re-scores its candidates per pair (pair_costs); each kept cost must be
    # what align.pairwise_alignment gives that pair alone (window_costs).
    feats, tags = _signature_features(built["db"])
    kept = library.search_transitions(feats, tags)
    assert len(kept) > 20
    alone = [library.window_costs(feats[a], [sa], feats[b], [sb])[0, 0]
             for a, sa, b, sb in zip(kept.from_clip, kept.from_sample, kept.to_clip, kept.to_sample)]
    np.testing.assert_allclose(kept.cost, alone, rtol=1e-9, atol=1e-12)
    # At most k per (clip, 1 s exit bin, tag), cheapest first.
    groups = {}
    for a, sa, t, c in zip(kept.from_clip, kept.from_sample, kept.tag, kept.cost):
        groups.setdefault((a, sa // library.FEATURE_RATE, t), []).append(c)
    assert max(len(g) for g in groups.values()) <= 4 and all(g == sorted(g) for g in groups.values())


def test_the_search_is_the_same_in_chunks_and_threads(built):
    # Chunks are cut between clips and each clip's bins are ranked whole: small chunks
    # searched by two threads keep exactly the rows of one chunk in one thread.
    feats, tags = _signature_features(built["db"])
    one = library.search_transitions(feats, tags)
    many = library.search_transitions(feats, tags, library.SearchOptions(jobs=2, chunk_windows=16))
    assert one.tags == many.tags and len(one) == len(many)
    for col in ("from_clip", "from_sample", "to_clip", "to_sample", "tag"):
        np.testing.assert_array_equal(getattr(one, col), getattr(many, col))
    np.testing.assert_allclose(one.cost, many.cost, rtol=1e-12)
    assert [(c.from_clip, c.to_clip, c.cost) for c in library.find_transitions(feats, tags)] == \
        [(int(a), int(b), float(c)) for a, b, c in zip(one.from_clip, one.to_clip, one.cost)]


def test_a_pool_and_a_dask_cluster_make_the_library_of_a_local_run(tmp_path):
    # Clips get their ids in input order whatever reads them: the same library (its
    # digest: every row but the run's times) from one process, a pool of two, Dask.
    from mocapfit.cli.index import run_index

    files = [WALK, RUN, OTHER]
    digests = {}
    for name, kw in (("local", {}), ("pool", {"jobs": 2})):
        run_index(files, tmp_path / f"{name}.sqlite", **kw)
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as c:
        run_index(files, tmp_path / "dask.sqlite", scheduler=c.scheduler_address)
    for name in ("local", "pool", "dask"):
        with library.Library(tmp_path / f"{name}.sqlite") as lib:
            digests[name] = lib.digest()
            assert lib.stats()["transitions"] > 0
    assert digests["pool"] == digests["local"] and digests["dask"] == digests["local"]


def test_two_workers_store_each_signature_as_one_does(tmp_path):
    # With --jobs 2 the next signature's search runs while the last one's rows are
    # inserted: the same library as one worker, also when a re-index drops a signature
    # (Eyes Japan's skeleton loses its only clip) and searches another again.
    from mocapfit.cli.index import run_index

    for files in ([WALK, RUN, OTHER], [WALK, OTHER], [WALK, RUN]):
        digests, counts = {}, {}
        for jobs in (1, 2):
            db = tmp_path / f"jobs{jobs}.sqlite"
            run_index(files, db, jobs=jobs)
            with library.Library(db) as lib:
                digests[jobs] = lib.digest()
                stats = lib.stats()
                counts[jobs] = (len(stats["skeletons"]), stats["transitions"])
        assert digests[2] == digests[1], files
        assert counts[2] == counts[1] and counts[1][0] == (2 if OTHER in files else 1) and counts[1][1] > 0


def test_exits_sort_as_a_five_key_lexsort():
    # The plan reads the index's exits sorted by (clip, sample, to clip, to sample, cost)
    # through one packed key where it fits, five keys where it does not: the same order.
    from mocapfit.library.plan import _exit_order

    rng = np.random.default_rng(7)
    for n_clip, n_samp in ((40, 30), (3_000_000, 2_000_000)):  # the second overflows a packed key
        a, b = rng.integers(0, n_clip, 5000), rng.integers(0, n_clip, 5000)
        sa, sb = rng.integers(0, n_samp, 5000), rng.integers(0, n_samp, 5000)
        cost = rng.integers(0, 4, 5000) / 4.0  # ties on every key but the last
        a[:50], sa[:50], b[:50], sb[:50] = a[50], sa[50], b[50], sb[50]
        np.testing.assert_array_equal(_exit_order(a, sa, b, sb, cost), np.lexsort((cost, sb, b, sa, a)))


def test_transitions_read_in_columns_of_unequal_lengths_are_a_damaged_library(built, monkeypatch):
    """The planner reads the transitions' columns apart and joins them by position: a
    short column (a read that went wrong) is one line naming the library, not rows
    shifted onto other transitions."""
    from mocapfit.library import plan as P

    read = P._transitions

    def short_cost(db):
        a, at, b, bt, cost = read(db)
        return a, at, b, bt, cost[:-1]

    monkeypatch.setattr(P, "_transitions", short_cost)
    with pytest.raises(library.MocapfitError, match=r"transitions table is damaged") as e:
        library.plan_sequence(built["db"], "walk:2s, run:1s, walk")
    assert str(built["db"]) in str(e.value) and "\n" not in str(e.value)
