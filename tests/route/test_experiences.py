"""Life-long maps (issue 14): experiences in the file, the version-1 migration, every matcher on
several experiences, map add / remove-experience / info, eval --map, localize --update-map, and a
map add killed at random moments."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tubeloc.cli import main
from tubeloc.errors import ConfigError, DataError
from tubeloc.io.frames import open_source
from tubeloc.match import MATCHERS, create_matcher, match_all
from tubeloc.match.experiences import ExperienceConfig, ExperienceMatcher, bind
from tubeloc.route.build import build_like, places_synchronized
from tubeloc.route.builders import build_maps
from tubeloc.route.routemap import SCHEMA_VERSION, RouteMap

REPO = Path(__file__).resolve().parents[2]

# The version-1 layout (tubeloc before issue 14), written here from a map today's code built.
_V1_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE frames (row INTEGER PRIMARY KEY, frame_index INTEGER NOT NULL,
                     name TEXT NOT NULL, timestamp REAL, lat REAL, lon REAL,
                     motion TEXT NOT NULL);
CREATE TABLE descriptor_sets (key TEXT PRIMARY KEY, name TEXT NOT NULL,
                     config TEXT NOT NULL, metric TEXT NOT NULL, dtype TEXT NOT NULL,
                     n INTEGER NOT NULL, dim INTEGER NOT NULL, array TEXT NOT NULL);
CREATE TABLE arrays (name TEXT NOT NULL, chunk INTEGER NOT NULL, dtype TEXT NOT NULL,
                     shape TEXT NOT NULL, data BLOB NOT NULL, PRIMARY KEY (name, chunk));
CREATE TABLE keyframes (id INTEGER PRIMARY KEY, frame_index INTEGER NOT NULL,
                     ref_row INTEGER NOT NULL, attrs TEXT NOT NULL);
"""


def write_v1(route: RouteMap, path: Path) -> Path:
    """``route`` in the version-1 file layout (what tubeloc wrote before schema version 2)."""
    conn = sqlite3.connect(path)
    with conn:
        conn.executescript(_V1_SCHEMA)
        meta = {**route.meta, "schema_version": 1, "package_version": "0.1.0"}
        conn.executemany(
            "INSERT INTO meta VALUES (?, ?)", [(k, json.dumps(v)) for k, v in meta.items()]
        )
        f = route.frames
        conn.executemany(
            "INSERT INTO frames VALUES (?, ?, ?, ?, ?, ?, ?)",
            [
                (i, int(f.frame_index[i]), f.name[i], None, None, None, f.motion[i])
                for i in range(len(f))
            ],
        )

        def put(name: str, a: np.ndarray) -> None:
            a = np.ascontiguousarray(a)
            conn.execute(
                "INSERT INTO arrays VALUES (?, 0, ?, ?, ?)",
                (name, a.dtype.str, json.dumps(list(a.shape)), a.tobytes()),
            )

        for d in route.descriptor_sets.values():
            put(f"descriptors/{d.key}", d.data)
            put(f"descriptors/{d.key}/frame_index", d.frame_index)
            conn.execute(
                "INSERT INTO descriptor_sets VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (d.key, d.name, json.dumps(d.config, sort_keys=True), d.metric, d.data.dtype.str,
                 d.data.shape[0], d.data.shape[1], f"descriptors/{d.key}"),
            )  # fmt: skip
        for kf in route.keyframes:
            conn.execute(
                "INSERT INTO keyframes VALUES (?, ?, ?, ?)",
                (kf.id, kf.frame_index, kf.ref_row, json.dumps(kf.attrs)),
            )
        for name, a in route.arrays.items():
            put(name, a)
    conn.close()
    return path


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    from tubeloc.synth import tiny_dataset

    return tiny_dataset(tmp_path_factory.mktemp("street")).parent


@pytest.fixture(scope="module")
def maps(street):
    """One map per builder of the reference, each with night_stops added (synchronized
    placement is wrong for a traversal with a stop, which is fine for the protocol tests)."""
    ref = open_source(street / "reference")
    night = open_source(street / "night_stops")
    matchers = {n: create_matcher(n) for n in MATCHERS.names()}
    built = build_maps(ref, matchers)
    out = {}
    for name in matchers:
        route = built[name]
        if id(route) not in {id(v[0]) for v in out.values()}:
            sub = build_like(route, night)
            multi = RouteMap(
                route.frames, dict(route.descriptor_sets), list(route.keyframes),
                dict(route.arrays), dict(route.meta),
            )  # fmt: skip
            multi.add_experience(sub, places_synchronized(route, sub), "night", {"light": "night"})
            out[name] = (route, multi)
        else:
            out[name] = next(v for v in out.values() if v[0] is route)
    return out


def test_v1_map_migrates_on_open_and_answers_the_same(street, tmp_path, maps) -> None:
    for name in ("nn", "fmpr"):
        route = maps[name][0]
        v1 = write_v1(route, tmp_path / f"{name}_v1.tlmap")
        back = RouteMap.load(v1)
        assert back.meta["migrated_from_schema"] == 1 and back.n_experiences == 1
        assert back.summary()["schema_version"] == SCHEMA_VERSION == 2
        assert back.summary()["experiences"][0]["id"] == 0
        frames = [f.image for f in open_source(street / "night_stops")]
        a = match_all(create_matcher(name), route, frames)
        b = match_all(create_matcher(name), back, frames)
        assert [m.ref_index for m in a] == [m.ref_index for m in b]
        assert np.allclose([m.score for m in a], [m.score for m in b], equal_nan=True)
        # the next save writes version 2, with the one experience
        again = RouteMap.load(back.save(tmp_path / f"{name}_v2.tlmap"))
        assert again.meta["schema_version"] == 2 and "migrated_from_schema" in again.meta
        con = sqlite3.connect(tmp_path / f"{name}_v2.tlmap")
        assert con.execute("SELECT id FROM experiences").fetchall() == [(0,)]
        con.close()


def test_experiences_round_trip_and_removal(tmp_path, maps) -> None:
    _single, multi = maps["fmpr"]
    path = multi.save(tmp_path / "m.tlmap")
    back = RouteMap.load(path)
    assert back.n_experiences == 2
    exp = back.experiences[0]
    orig = multi.experiences[0]
    assert exp.id == 1 and exp.name == "night" and exp.conditions == {"light": "night"}
    assert np.array_equal(exp.place, orig.place)
    assert exp.route.meta["builder"] == "fmpr" and len(exp.route.keyframes) == len(
        orig.route.keyframes
    )
    for key, d in orig.route.descriptor_sets.items():
        assert np.array_equal(exp.route.descriptors(key).data, d.data)
    assert set(exp.route.arrays) == set(orig.route.arrays)
    info = back.summary()["experiences"]
    assert [e["id"] for e in info] == [0, 1] and info[1]["conditions"] == {"light": "night"}
    with pytest.raises(ConfigError, match="experience 0"):
        back.remove_experience(0)
    with pytest.raises(ConfigError, match="no experience 7"):
        back.remove_experience(7)
    back.remove_experience(1)
    # the id of a removed last experience is not handed out again
    again = back.add_experience(exp.route, exp.place, "again")
    assert again.id == 2


def test_a_missing_place_array_is_a_data_error(tmp_path, maps) -> None:
    path = maps["nn"][1].save(tmp_path / "m.tlmap")
    con = sqlite3.connect(path)
    with con:
        con.execute("DELETE FROM arrays WHERE name = 'experience/1/place'")
    con.close()
    with pytest.raises(DataError, match=r"m\.tlmap.*experience 1 has no 'place'"):
        RouteMap.load(path)


@pytest.mark.parametrize("name", sorted(MATCHERS.names()))
def test_every_matcher_uses_every_experience(street, maps, name) -> None:
    single, multi = maps[name]
    frames = [f.image for f in open_source(street / "night_stops")]
    # one experience: bind is the matcher itself (its answers unchanged)
    m = create_matcher(name)
    assert bind(m, single) is m
    select = ExperienceConfig(combine="select")
    bound = bind(create_matcher(name), multi, select)
    assert isinstance(bound, ExperienceMatcher) and bound.name == name
    default = create_matcher(name)
    fused_by_default = getattr(default, "experiences_combine", "select") == "fuse"
    assert (bind(default, multi) is default) == fused_by_default
    answers = _run(bound, frames)
    assert len(answers) == len(frames)
    places = set(single.frames.frame_index.tolist())
    answered = [a for a in answers if a.ref_index >= 0]
    assert answered, name
    assert all(a.ref_index in places for a in answered)
    # the answer is the best experience's (recent mean score by default; this frame's score
    # with select=frame), in place index, each experience run on its own
    exp = multi.experiences[0]
    alone = [_run(bind(create_matcher(name), r), frames) for r in (single, exp.route)]
    lut = exp.place_lookup()
    frame_mode = _run(
        bind(create_matcher(name), multi, ExperienceConfig(select="frame", combine="select")),
        frames,
    )
    for mode, got in (("recent", answers), ("frame", frame_mode)):
        history: list[list[float]] = []
        for q, a in enumerate(got):
            a0, a1 = alone[0][q], alone[1][q]
            where = [a0.ref_index, int(lut[a1.ref_index]) if a1.ref_index >= 0 else -1]
            s = [
                float(x.score) if p >= 0 and np.isfinite(x.score) else -np.inf
                for x, p in zip((a0, a1), where, strict=True)
            ]
            history.append([v if np.isfinite(v) else 0.0 for v in s])
            key = s if mode == "frame" else np.mean(history[-10:], axis=0).tolist()
            key = [k if np.isfinite(v) else -np.inf for k, v in zip(key, s, strict=True)]
            if not np.isfinite(max(key)):
                assert a.ref_index < 0, (mode, q)
                continue
            win = int(np.argmax(key))
            assert (int(a.extra["experience"]), a.ref_index) == (win, where[win]), (mode, q)
    assert {int(a.extra["experience"]) for a in answered} == {0, 1}
    for a in answered:
        if a.candidates is not None:
            assert len(set(a.candidates.tolist())) == len(a.candidates)
            assert set(a.candidates.tolist()) <= places


def _run(matcher, frames):
    out = []
    for f in frames:
        a = matcher.step(f)
        if a.state != "pending":
            out.append(a)
    out.extend(matcher.flush())
    return sorted(out, key=lambda a: a.query_index)


def test_places_on_an_experience_that_shows_the_query(street, maps) -> None:
    """nn on a map whose experience 1 *is* the query: every frame finds its own place."""
    single = maps["nn"][0]
    night = open_source(street / "night_stops")
    sub = build_like(single, night)
    multi = RouteMap(single.frames, dict(single.descriptor_sets), meta=dict(single.meta))
    place = np.arange(sub.n_frames) + 1000  # the query's frames as places 1000.. (a test map)
    multi.add_experience(sub, place, "self")
    answers = _run(bind(create_matcher("nn"), multi), [f.image for f in night])
    assert [a.ref_index for a in answers] == (np.arange(sub.n_frames) + 1000).tolist()


def _cli(*argv: str) -> int:
    return main([*argv, "-q"])


def test_map_add_info_remove_eval_localize_update(street, tmp_path, capsys) -> None:
    route = tmp_path / "r.tlmap"
    assert (
        _cli("map", "build", str(street / "reference"), "-o", str(route), "--methods", "nn,tubing")
        == 0
    )
    capsys.readouterr()
    before = route.read_bytes()
    # a bad condition fails before any work, the map untouched
    assert main(["map", "add", str(route), str(street / "night_stops"), "--condition", "x"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    assert route.read_bytes() == before
    gt = street / "gt" / "night_stops.csv"
    assert _cli("map", "add", str(route), str(street / "night_stops"), "--gt", str(gt),
                "--condition", "light=night") == 0  # fmt: skip
    added = json.loads(capsys.readouterr().out)
    assert added["experience"] == 1 and added["alignment"].startswith("gt:")
    assert added["placed"] == added["frames"]  # every night frame has a true reference
    # self-aligned: low-confidence frames get no place; --new-places makes them places
    assert (
        _cli("map", "add", str(route), str(street / "day_beyond"), "--min-confidence", "0.6") == 0
    )
    aligned = json.loads(capsys.readouterr().out)
    assert aligned["alignment"] == "localized:tubing" and aligned["new_places"] == 0
    assert aligned["placed"] == aligned["aligned"] and aligned["unaligned"] > 0
    out2 = tmp_path / "r2.tlmap"
    assert _cli("map", "add", str(route), str(street / "day_beyond"), "--min-confidence",
                "0.6", "--new-places", "-o", str(out2)) == 0  # fmt: skip
    grown = json.loads(capsys.readouterr().out)
    assert grown["new_places"] == aligned["unaligned"] and grown["placed"] == grown["frames"]
    assert RouteMap.load(out2).next_place() == 76 + grown["new_places"]
    assert _cli("map", "info", str(route)) == 0
    info = json.loads(capsys.readouterr().out)
    assert [(e["id"], e["name"]) for e in info["experiences"]] == [
        (0, "reference"), (1, "night_stops"), (2, "day_beyond"),
    ]  # fmt: skip
    assert info["experiences"][1]["conditions"] == {"light": "night"}
    assert _cli("map", "remove-experience", str(route), "2") == 0
    assert json.loads(capsys.readouterr().out)["experiences"] == 2
    # eval --map: the ground truth indexes the map's places (= the reference's frames)
    out = tmp_path / "eval"
    args = ["--methods", "nn,tubing", "--out", str(out), "--no-plots"]
    night = str(street / "night_stops")
    assert _cli("eval", "--map", str(route), "--query", night, "--gt", str(gt), *args) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["methods"]) == {"nn", "tubing"}
    # the night query against a map holding that night: nearly perfect
    assert metrics["methods"]["nn"]["precision_at_full_recall"]["2"] > 0.9
    # an `unknown` answer (below --min-confidence) matched no place: no experience named
    res2 = tmp_path / "loc2.jsonl"
    assert _cli("localize", str(route), str(street / "day_beyond"), "--method", "nn", "--out",
                str(res2), "--min-confidence", "0.15") == 0  # fmt: skip
    lines2 = [json.loads(x) for x in res2.read_text().splitlines()]
    assert any(x["state"] == "unknown" for x in lines2) and any("experience" in x for x in lines2)
    assert all("experience" not in x for x in lines2 if x["state"] == "unknown")
    # localize names the experience; --update-map appends the drive
    res = tmp_path / "loc.jsonl"
    assert _cli("localize", str(route), str(street / "day_beyond"), "--method", "nn", "--out",
                str(res), "--update-map") == 0  # fmt: skip
    lines = [json.loads(x) for x in res.read_text().splitlines()]
    assert {x.get("experience") for x in lines if x["reference"] is not None} <= {
        "reference", "night_stops",
    }  # fmt: skip
    assert any("experience" in x for x in lines)
    grown_map = RouteMap.load(route)
    assert grown_map.n_experiences == 3 and grown_map.experiences[-1].name == "day_beyond"
    assert grown_map.experiences[-1].info["alignment"] == "localized:nn"


def test_map_add_killed_at_random_moments(street, tmp_path) -> None:
    """SIGKILL during ``map add``: the map opens with the old experiences or the new ones."""
    route = tmp_path / "r.tlmap"
    assert _cli("map", "build", str(street / "reference"), "-o", str(route), "--methods", "nn") == 0
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    cmd = [sys.executable, "-m", "tubeloc", "map", "add", str(route), str(street / "night_stops"),
           "--gt", "synchronized", "-q"]  # fmt: skip
    rng = np.random.default_rng(3)
    seen = set()
    for _ in range(4):
        n_before = RouteMap.load(route).n_experiences
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(float(rng.uniform(0.3, 3.0)))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
        n_after = RouteMap.load(route).n_experiences  # opens, whole
        assert n_after in (n_before, n_before + 1)
        seen.add(n_after - n_before)
    assert RouteMap.load(route).n_experiences >= 1


# ---- fusion of experiences inside a matcher (experiences.combine = "fuse") ------------------


def test_fuse_z_rules() -> None:
    from tubeloc.match.experiences import fuse_z

    z = np.array([[0.0, -2.0, 1.0], [np.nan, -4.0, 3.0]])
    assert fuse_z(z, "min", 1.0).tolist() == [0.0, -4.0, 1.0]
    assert fuse_z(z, "mean", 1.0).tolist() == [0.0, -3.0, 2.0]
    mix = fuse_z(z, "mix", 1.0)
    assert mix[0] == 0.0  # one experience at that place: its own z
    assert -4.0 < mix[1] < -3.0 and 1.0 < mix[2] < 2.0  # between the best and the mean
    expected = -np.log((np.exp(2.0) + np.exp(4.0)) / 2)
    assert mix[1] == pytest.approx(expected)
    assert fuse_z(z, "mix", 0.0).tolist() == fuse_z(z, "mean", 1.0).tolist()  # beta -> 0
    for rule in ("mix", "min", "mean"):
        assert fuse_z(z[:1], rule, 0.7).tolist() == z[0].tolist()


def test_experience_rows_take_the_middle_frame_of_a_place(maps) -> None:
    from tubeloc.match.experiences import experience_rows
    from tubeloc.route.routemap import Experience

    single, multi = maps["fmpr"]
    sub = multi.experiences[0].route
    frames = single.frames.frame_index
    n = sub.n_frames
    place = np.full(n, -1, np.int64)
    place[:3] = frames[5]  # three frames of one place (a stop): the middle one, row 1
    place[3] = frames[7]
    place[4] = 10**6  # a place the map does not have
    exp = Experience(1, "t", {}, sub, place)
    key = create_matcher("fmpr").descriptor.key
    data, rows = experience_rows(frames, exp, key)
    assert rows.shape == (len(frames),)
    assert rows[5] == 1 and rows[7] == 3
    assert (np.delete(rows, [5, 7]) == -1).all()
    assert len(data) == n
    with pytest.raises(ConfigError, match="holds no 'nope' descriptors"):
        experience_rows(frames, exp, "nope")


def _precision(answers, truth, tol=2) -> float:
    """Share of the frames with a true place answered within ``tol`` of it."""
    inside = [a for a in answers if truth[a.query_index] >= 0]
    return float(np.mean([abs(a.ref_index - truth[a.query_index]) <= tol for a in inside]))


def test_fused_experiences_answer_from_the_experience_that_shows_the_query(street, maps) -> None:
    """A map of the day reference + the night drive itself (placed by its ground truth),
    fused into FMPR's belief: one matcher (not a track per experience), answers in the map's
    places, near-perfect where the day map alone is not; it names experience 1 as the best."""
    from tubeloc.io.groundtruth import read_ground_truth

    name, drive = "fmpr", "night_stops"
    single = maps[name][0]
    night = open_source(street / drive)
    frames = [f.image for f in night]
    truth = read_ground_truth(street / "gt" / f"{drive}.csv", len(night), single.n_frames)
    o, v = truth.offsets, truth.values
    exact = np.array([v[o[q] + (o[q + 1] - o[q]) // 2] if o[q + 1] > o[q] else -1
                      for q in range(len(night))])  # fmt: skip
    sub = build_like(single, night)
    multi = RouteMap(
        single.frames, dict(single.descriptor_sets), list(single.keyframes),
        dict(single.arrays), dict(single.meta),
    )  # fmt: skip
    multi.add_experience(sub, exact, "night")  # original frame indices are the places
    fuse = ExperienceConfig(combine="fuse")
    bound = bind(create_matcher(name), multi, fuse)
    assert not isinstance(bound, ExperienceMatcher)
    fused = _run(bound, frames)
    alone = _run(bind(create_matcher(name), single), frames)
    assert len(fused) == len(frames)
    p_fused, p_alone = _precision(fused, exact), _precision(alone, exact)
    assert p_alone < 0.6 and p_fused > 0.95, (p_fused, p_alone)
    named = [int(a.extra["experience"]) for a in fused if a.extra]
    assert named and np.mean(np.array(named) == 1) > 0.8
    # a one-experience map is the plain matcher whatever combine says
    m = create_matcher(name)
    assert bind(m, single, fuse) is m
    # matchers without fusion keep one track per experience
    assert isinstance(bind(create_matcher("nn"), maps["nn"][1], fuse), ExperienceMatcher)


@pytest.mark.parametrize("rule", ["mix", "min", "mean"])
def test_seqslam_fuses_the_experiences_difference_columns(street, maps, rule) -> None:
    """SeqSLAM with fusion: each column is the experiences' robust z-scores carried to the
    map's places, fused, then enhanced along the map's rows (recomputed here by hand)."""
    from tubeloc.match.experiences import experience_rows, fuse_z
    from tubeloc.match.fmpr.belief import robust_scale
    from tubeloc.match.sequence import enhance_column
    from tubeloc.route.rows import distances

    single, multi = maps["seqslam"]
    m = bind(create_matcher("seqslam"), multi, ExperienceConfig(combine="fuse", fuse=rule))
    frame = next(iter(open_source(street / "night_stops"))).image
    m.step(frame)
    q = np.atleast_2d(m.descriptor.describe_query(frame))
    key = m.descriptor.key
    frames = single.frames.frame_index
    z = np.full((2, len(frames)), np.nan)
    col = distances(m.descriptor, q, single.descriptors(key).data)
    z[0] = (col - robust_scale(col)[0]) / robust_scale(col)[1]
    data, rows = experience_rows(frames, multi.experiences[0], key)
    theirs = distances(m.descriptor, q, np.asarray(data))
    have = rows >= 0
    z[1, have] = (theirs[rows[have]] - robust_scale(theirs)[0]) / robust_scale(theirs)[1]
    cfg = m.config
    want = enhance_column(
        fuse_z(z, rule, 1.0).astype(np.float32), cfg.enhance_window // 2, cfg.sigma_floor,
        m._above,
    )  # fmt: skip
    got = m._enhanced[0, m._pad : m._pad + len(frames)]
    assert np.allclose(got, want, atol=1e-5)
    plain = create_matcher("seqslam")
    plain.reset(single)
    plain.step(frame)
    assert not np.allclose(plain._enhanced[0], m._enhanced[0])  # the experience counted


def test_fusion_needs_the_belief_tracker(maps) -> None:
    m = create_matcher("fmpr", {"fmpr": {"tracker": "tube"}})
    with pytest.raises(ConfigError, match="tracker=belief"):
        bind(m, maps["fmpr"][1], ExperienceConfig(combine="fuse"))
    with pytest.raises(ConfigError, match=r"experiences\.combine"):
        ExperienceConfig(combine="pool")  # type: ignore[arg-type]


def test_fused_fmpr_on_a_map_read_on_demand_answers_the_same(street, maps, tmp_path) -> None:
    """Fusion over experiences whose rows are read on demand (a large map) gives the answers
    of the map held in memory."""
    from tubeloc.route.rows import is_lazy

    _, multi = maps["fmpr"]
    path = multi.save(tmp_path / "m.tlmap")
    frames = [f.image for f in open_source(street / "night_stops")][:40]
    got = {}
    for lazy in (False, True):
        route = RouteMap.load(path, lazy=lazy)
        key = create_matcher("fmpr").descriptor.key
        assert is_lazy(route.experiences[0].route.descriptors(key).data) == lazy
        m = bind(create_matcher("fmpr"), route)
        assert not isinstance(m, ExperienceMatcher)  # fused (the default for fmpr)
        got[lazy] = [(a.ref_index, a.score, a.state) for a in _run(m, frames)]
    assert got[True] == got[False]
