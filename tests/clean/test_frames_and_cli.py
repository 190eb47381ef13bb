"""Route maps that keep their frames, and the cleaning commands end to end on a tiny route."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tubeloc.clean.frames import FrameStoreConfig, ReferenceFrames, record_frames
from tubeloc.clean.stream import clean_descriptor_sets, neighbour_views, use_clean_descriptors
from tubeloc.cli import main
from tubeloc.describe import DESCRIPTORS
from tubeloc.errors import ConfigError, DataError
from tubeloc.io.frames import open_source
from tubeloc.route.build import build_route_map
from tubeloc.route.routemap import RouteMap
from tubeloc.synth.route import tiny_dataset


@pytest.fixture(scope="module")
def route_data(tmp_path_factory) -> Path:
    return tiny_dataset(tmp_path_factory.mktemp("clean"), truth=True).parent


def _build(folder: Path, mode: str, out: Path) -> RouteMap:
    source = record_frames(open_source(folder), FrameStoreConfig(mode))
    route = build_route_map(source, [DESCRIPTORS.create("lowres")])
    info = source.store(route)
    assert info["mode"] == mode
    route.save(out)
    return RouteMap.load(out)


def test_truth_folders(route_data):
    truth = route_data / "truth"
    assert sorted(p.name for p in (truth / "night_stops").iterdir()) == [
        "background",
        "masks",
        "masks_reference",
    ]
    assert not (truth / "reference" / "masks_reference").exists()
    frames = sorted((route_data / "night_stops").glob("*.png"))
    masks = sorted((truth / "night_stops" / "masks").glob("*.png"))
    assert len(frames) == len(masks)
    # outside the occluder mask the background is the frame itself
    backgrounds = sorted((truth / "night_stops" / "background").glob("*.png"))
    for f, m, b in zip(frames[:20], masks[:20], backgrounds[:20], strict=True):
        image, back = cv2.imread(str(f)), cv2.imread(str(b))
        mask = cv2.imread(str(m), cv2.IMREAD_GRAYSCALE) > 127
        grown = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        assert np.abs(image.astype(int) - back)[~grown].max() <= 2


@pytest.mark.parametrize("mode", ["source", "thumbs"])
def test_frames_round_trip(route_data, tmp_path, mode):
    route = _build(route_data / "reference", mode, tmp_path / "r.tlmap")
    frames = ReferenceFrames(route)
    original = cv2.imread(str(sorted((route_data / "reference").glob("*.png"))[5]))
    got = frames[5]
    if mode == "source":
        assert np.array_equal(got, original)
    else:
        assert got.shape == original.shape  # 96 px wide: under the thumbnail width
        assert np.abs(got.astype(int) - original).mean() < 6
    assert 5 in frames and 10_000 not in frames
    with pytest.raises(DataError, match="not in the route map"):
        frames[10_000]


def test_neighbour_views_order_and_map_edge(route_data, tmp_path):
    """The matched frame first, then ``r + s, r − s, r + 2s, …`` as far as the map holds them."""
    route = _build(route_data / "reference", "thumbs", tmp_path / "r.tlmap")
    frames = ReferenceFrames(route)
    views, masks = neighbour_views(frames, 6, 3, 2)
    for got, index in zip(views, (6, 8, 4), strict=True):
        assert np.array_equal(got, frames[index])
    assert masks == [None, None, None]  # the map stores no object masks
    first = min(route.frames.frame_index.tolist())
    views, _ = neighbour_views(frames, first, 3, 1)  # nothing before the first frame
    for got, index in zip(views, (first, first + 1, first + 2), strict=True):
        assert np.array_equal(got, frames[index])
    assert len(neighbour_views(frames, 6, 1, 5)[0]) == 1


def test_cut_stored_thumbnail_is_an_error(route_data, tmp_path):
    """A stored JPEG cut short decodes as partly grey with OpenCV alone: it must be refused."""
    route = _build(route_data / "reference", "thumbs", tmp_path / "r.tlmap")
    jpeg = route.arrays["frame_store/jpeg"]
    offsets = route.arrays["frame_store/offsets"]
    a, b = int(offsets[5]), int(offsets[6])
    keep = (b - a) // 2  # frame 5's file cut to its first half (its end marker lost)
    route.arrays["frame_store/jpeg"] = np.concatenate([jpeg[: a + keep], jpeg[b:]])
    shifted = offsets.copy()
    shifted[6:] -= (b - a) - keep
    route.arrays["frame_store/offsets"] = shifted
    frames = ReferenceFrames(route)
    assert frames[4].shape == frames[6].shape  # the neighbours are intact
    with pytest.raises(DataError, match="thumbnail of reference frame 5 is damaged"):
        frames[5]


def test_changed_or_missing_source_is_an_error(route_data, tmp_path):
    import shutil

    copy = tmp_path / "ref"
    shutil.copytree(route_data / "reference", copy)
    route = _build(copy, "source", tmp_path / "r.tlmap")
    target = sorted(copy.glob("*.png"))[3]
    cv2.imwrite(str(target), 255 - cv2.imread(str(target)))
    with pytest.raises(DataError, match="digest differs"):
        ReferenceFrames(route)[3]
    shutil.rmtree(copy)
    with pytest.raises(DataError, match="is gone"):
        ReferenceFrames(route)[4]


def test_map_without_frames_is_refused(route_data, tmp_path):
    route = build_route_map(open_source(route_data / "reference"), [DESCRIPTORS.create("lowres")])
    with pytest.raises(DataError, match="keeps no reference frames"):
        ReferenceFrames(route)
    with pytest.raises(ConfigError):
        FrameStoreConfig("everything")  # type: ignore[arg-type]


def _run(*argv: str) -> int:
    return main([str(a) for a in argv])


def test_cli_end_to_end(route_data, tmp_path, capsys):
    ref, query = route_data / "reference", route_data / "day_beyond"
    masks = route_data / "truth" / "reference" / "masks"
    assert (
        _run(
            "map",
            "build",
            ref,
            "-o",
            tmp_path / "m.tlmap",
            "--methods",
            "nn",
            "--keep-frames",
            "thumbs",
            "--clean",
            f"masks:{masks}",
        )
        == 0
    )
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["frame_store"]["mode"] == "thumbs" and info["frame_store"]["bytes_per_frame"] > 8
    assert info["clean"]["cleaned"] > 0
    route = RouteMap.load(tmp_path / "m.tlmap")
    keys = clean_descriptor_sets(route)
    assert keys and not np.array_equal(
        use_clean_descriptors(route).descriptor_sets[keys[0]].data,
        route.descriptor_sets[keys[0]].data,
    )
    assert ReferenceFrames(route).has_masks
    out = tmp_path / "cleaned"
    assert (
        _run(
            "clean",
            query,
            "--route",
            tmp_path / "m.tlmap",
            "--mapdiff",
            "--model",
            "reference",
            "--fill-views",
            "3",
            "-o",
            out,
            "--save-masks",
        )
        == 0
    )
    assert len(list(out.glob("*.png"))) == len(list(query.glob("*.png")))
    assert len(list((out / "masks").glob("*.png"))) == len(list(query.glob("*.png")))
    lines = tmp_path / "loc.jsonl"
    assert (
        _run(
            "localize",
            tmp_path / "m.tlmap",
            query,
            "--method",
            "nn",
            "--clean",
            "mapdiff",
            "--out",
            lines,
        )
        == 0
    )
    assert "clean_ms" in capsys.readouterr().err
    assert len(lines.read_text().splitlines()) == len(list(query.glob("*.png")))


def test_cli_errors(route_data, tmp_path, capsys):
    query = route_data / "day_beyond"
    assert _run("clean", query, "--mapdiff", "-o", tmp_path / "o") == 2
    assert "needs --route" in capsys.readouterr().err
    assert (
        _run(
            "map", "build", route_data / "reference", "-o", tmp_path / "m.tlmap", "--clean", "cars"
        )
        == 2
    )
    assert (
        _run(
            "map",
            "build",
            route_data / "reference",
            "-o",
            tmp_path / "n.tlmap",
            "--methods",
            "nn",
            "--keep-frames",
            "off",
        )
        == 0
    )
    assert (
        _run("clean", query, "--route", tmp_path / "n.tlmap", "--mapdiff", "-o", tmp_path / "o")
        == 1
    )
    assert "keeps no reference frames" in capsys.readouterr().err


@pytest.mark.parametrize("mode", ["source", "thumbs"])
def test_recording_passes_on_the_luma_every_other_path_reads(route_data, tmp_path, mode):
    """A map built through the frame recording (``map build --keep-frames``) holds the same
    descriptors as one built from the luma source: an image folder decodes JPEG luma straight
    from the file, which differs from converting the decoded colour frame where colours
    saturate (the decoded RGB clips)."""
    from tubeloc.io.frames import SourceOptions

    rng = np.random.default_rng(0)
    jpegs = tmp_path / "jpegs"
    jpegs.mkdir()
    for i in range(12):  # saturated colour blocks with noise: the decoded RGB clips
        img = np.zeros((120, 160, 3), np.int64)
        img[:, : 40 + 5 * i] = (255, 0, 0)
        img[:, 40 + 5 * i :] = (0, 0, 255)
        img[40:80] = (0, 255, 255)
        img = np.clip(img + rng.integers(-30, 30, img.shape), 0, 255).astype(np.uint8)
        assert cv2.imwrite(str(jpegs / f"{i:03d}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    plain = build_route_map(open_source(jpegs), [DESCRIPTORS.create("lowres")])
    recorded = _build(jpegs, mode, tmp_path / "r.tlmap")
    key = next(iter(plain.descriptor_sets))
    a, b = plain.descriptor_sets[key].data, np.asarray(recorded.descriptor_sets[key].data)
    assert np.array_equal(a, b)
    # ... which converting the colour frame would not give (the test can fail)
    colour = next(iter(open_source(jpegs, SourceOptions(luma=False)))).image
    luma = next(iter(open_source(jpegs))).image
    assert not np.array_equal(cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY), luma)


def test_cli_fill_alignment_options(route_data, tmp_path, monkeypatch, capsys):
    """``--fill-hole-flow / --fill-hole-margin / --[no-]fill-ecc`` reach the fill's alignment;
    their defaults are those of ``fill_alignment()``; a bad choice is a usage error."""
    from tubeloc.clean import stream
    from tubeloc.clean.fill import fill_alignment
    from tubeloc.cli import build_parser
    from tubeloc.cli.clean_cmd import _scene_cleaner

    assert _run("map", "build", route_data / "reference", "-o", tmp_path / "m.tlmap",
                "--methods", "nn") == 0  # fmt: skip
    capsys.readouterr()
    seen = {}

    class Spy:
        def __init__(self, *args, fill=None, **kwargs):
            seen["fill"] = fill

    monkeypatch.setattr(stream, "SceneCleaner", Spy)
    base = ["clean", str(route_data / "day_beyond"), "--route", str(tmp_path / "m.tlmap")]
    base += ["--mapdiff", "--model", "reference", "-o", str(tmp_path / "o")]
    _scene_cleaner(build_parser().parse_args(base))
    assert seen["fill"].align == fill_alignment()
    args = build_parser().parse_args(
        [*base, "--fill-hole-flow", "membrane", "--fill-hole-margin", "3", "--no-fill-ecc"]
    )
    _scene_cleaner(args)
    a = seen["fill"].align
    assert (a.hole_flow, a.hole_margin_px, a.ecc) == ("membrane", 3, False)
    assert _run(*base, "--fill-hole-flow", "plane") == 2
