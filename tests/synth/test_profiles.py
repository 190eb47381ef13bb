"""Speed profiles: positions, stops, the Nordland reader and the profile spec parser."""

from __future__ import annotations

import numpy as np
import pytest

from tubeloc.errors import ConfigError, DataError
from tubeloc.synth.profiles import (
    ProfileConfig,
    auto_segment_start,
    make_motion,
    parse_profile_spec,
    read_speed_log,
)


@pytest.mark.parametrize("kind", ["constant", "varying", "stops"])
def test_positions_monotone_from_zero_to_length(kind) -> None:
    m = make_motion(ProfileConfig(kind=kind), 200.0, 10.0, seed=3)
    assert m.positions[0] == 0.0 and np.all(np.diff(m.positions) >= 0)
    assert m.positions[-1] <= 200.0 and m.positions[-1] > 200.0 - 2.0
    np.testing.assert_allclose(m.timestamps, np.arange(len(m)) / 10.0)
    again = make_motion(ProfileConfig(kind=kind), 200.0, 10.0, seed=3)
    np.testing.assert_array_equal(m.positions, again.positions)


def test_constant_known_answer() -> None:
    m = make_motion(ProfileConfig(speed=5.0), 10.0, 2.0)
    np.testing.assert_allclose(m.positions, [0, 2.5, 5, 7.5, 10])


def test_stops_have_zero_speed_and_dead_slow() -> None:
    cfg = ProfileConfig(kind="stops", n_stops=2, stop_s=3.0, n_dead_slow=1)
    m = make_motion(cfg, 300.0, 10.0, seed=1)
    assert np.all(m.speeds[m.stopped] == 0.0)
    # Two stops of 3 s at 10 fps: about 60 stopped frames in two runs.
    runs = np.flatnonzero(np.diff(np.r_[0, m.stopped.astype(int), 0]) == 1)
    assert len(runs) == 2 and 50 <= m.stopped.sum() <= 70
    crawl = (m.speeds > 0) & (m.speeds <= cfg.dead_slow_speed * cfg.speed * 1.01)
    assert crawl.sum() >= 3 * 10  # crawls around the stops and one on its own
    assert not make_motion(ProfileConfig(kind="varying"), 300.0, 10.0).stopped.any()


def test_different_seeds_differ_and_max_frames() -> None:
    a = make_motion(ProfileConfig(kind="stops"), 300.0, 10.0, seed=1)
    b = make_motion(ProfileConfig(kind="stops"), 300.0, 10.0, seed=2)
    assert len(a) != len(b) or not np.array_equal(a.positions, b.positions)
    assert len(make_motion(ProfileConfig(), 300.0, 10.0, max_frames=7)) == 7


def test_parse_profile_spec_and_errors() -> None:
    assert parse_profile_spec("constant:1.5").speed == 1.5
    n = parse_profile_spec("nordland:winter:100:60")
    assert (n.kind, n.log, n.start_s, n.duration_s) == ("nordland", "winter", 100.0, 60.0)
    with pytest.raises(ConfigError, match="unknown profile 'fast'"):
        parse_profile_spec("fast")
    with pytest.raises(ConfigError, match="is not a number"):
        parse_profile_spec("constant:quick")
    with pytest.raises(ConfigError, match="speed must be > 0"):
        parse_profile_spec("constant:0")
    with pytest.raises(ValueError, match="length must be > 0"):
        make_motion(ProfileConfig(), 0.0, 10.0)


def test_speed_log_reader_on_a_written_log(tmp_path) -> None:
    f = tmp_path / "log.csv"
    # HHMMSScc time of day, knots x 100; a corrupt row, a duplicate and an impossible speed.
    rows = ["tid,lat,lon,speed,course,alt"]
    for i in range(120):
        hh, mm, ss = 10, i // 60, i % 60
        kn = 0 if 40 <= i < 70 else 1944  # 10 m/s, with a 30 s stop
        rows.append(f"{hh}{mm:02d}{ss:02d}00,6343686,1040079,{kn},0,960")
    rows.insert(10, "322.28,-0.36,1.41,0,,")
    rows.insert(20, rows[20])
    rows[30] = rows[30].replace(",1944,", ",9999999,")
    f.write_text("\n".join(rows) + "\n")
    log = read_speed_log(f)
    assert np.all(np.diff(log.time) > 0) and log.time[0] == 0 and len(log.time) == 120
    assert log.speed.max() < 11 and abs(np.median(log.speed) - 10.0) < 0.01
    np.testing.assert_allclose(log.stops(), [[40, 70]])
    m = make_motion(
        ProfileConfig(kind="nordland", log=str(f), start_s=0, duration_s=119), 100.0, 10.0
    )
    assert m.stopped.sum() > 0 and m.positions[-1] == pytest.approx(100.0)
    with pytest.raises(DataError, match="speed log not found"):
        read_speed_log(tmp_path / "none.csv")
    with pytest.raises(ConfigError, match="give a season"):
        read_speed_log("autumn")


@pytest.mark.realdata
@pytest.mark.parametrize("season", ["spring", "summer", "fall", "winter"])
def test_nordland_logs(data_root, monkeypatch, season) -> None:
    monkeypatch.setenv("TUBELOC_DATA_ROOT", str(data_root))
    log = read_speed_log(season)
    assert 9 * 3600 < log.time[-1] < 11 * 3600
    assert 15 < log.speed.mean() < 25 and log.speed.max() < 45
    assert len(log.stops(min_duration=20)) >= 10
    start = auto_segment_start(log, 240.0)
    m = make_motion(ProfileConfig(kind="nordland", log=season), 400.0, 10.0)
    assert start > 0 and m.stopped.sum() >= 50  # the segment keeps a real stop
    assert m.positions[-1] / m.timestamps[-1] == pytest.approx(8.0, rel=0.02)
