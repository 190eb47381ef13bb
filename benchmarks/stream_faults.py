"""Stream faults: dropped, duplicated, black, over-exposed, resized and corrupt frames injected
into ``tubeloc localize`` (a folder source, ``--skip-bad-frames``) for every matcher.

The query is the synthetic reference traversal of :func:`tubeloc.synth.tiny_dataset` re-exposed
(gain 0.85, sensor noise), so every frame's true reference index is its file's number. A burst
of faults replaces ``--burst`` frames in the middle: the kinds in turn, a dropped frame is an
absent file, a duplicate a second copy (``frame_N_dup.png``), a corrupt frame cut PNG bytes, a
resized frame a half-size image. Checked per matcher: exit code 0 (never a crash); every output
record keeps the source's own index (its file's position in the folder's order) and name; no
readable frame is lost; and the recovery: frames after the burst until the first answer within
``--tolerance`` of the truth (0 = the first frame after the burst is right), reported with the
correct fraction before and after the burst.

The same burst is then injected into an MJPG AVI of the query (:func:`faulty_video`: no
"resized" — a container holds one frame size; a dropped frame is simply not in the file, a
corrupt one has the middle of its JPEG data zeroed), where the source's own index is the video
position and the output name ``<video>#<position>``; the same checks per matcher.

Usage::

    python benchmarks/stream_faults.py [--length 120] [--burst 12] [--json out/stream_faults.json]

``tests/robustness/test_stream_faults.py`` runs the same harness on the tiny street in CI.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

FAULTS = ("drop", "duplicate", "black", "overexposed", "resized", "corrupt")
# a container holds one frame size: no "resized" in a video
VIDEO_FAULTS = ("drop", "duplicate", "black", "overexposed", "corrupt")
NAME = re.compile(r"frame_(\d+)")


def make_route(root: Path, length: float | None = None) -> tuple[Path, dict[str, Path]]:
    """``(reference folder, {matcher: route map it runs on})``: one map per builder kind."""
    from tubeloc.cli import main
    from tubeloc.cli.map_cmd import _builder_for
    from tubeloc.match import MATCHERS
    from tubeloc.synth import tiny_dataset

    overrides = {} if length is None else {"length": float(length)}
    ref = tiny_dataset(root / "data", **overrides).parent / "reference"
    by_builder: dict[str, list[str]] = {}
    for name in MATCHERS.names():
        by_builder.setdefault(_builder_for([name], {}), []).append(name)
    routes = {}
    for builder, methods in by_builder.items():
        route = root / f"{builder}.tlmap"
        args = ["map", "build", str(ref), "-o", str(route), "--methods", ",".join(methods),
                "-q", "--metadata", str(ref / "metadata.csv")]  # fmt: skip
        with contextlib.redirect_stdout(io.StringIO()):
            code = main(args)
        if code != 0:
            raise RuntimeError(f"map build --methods {','.join(methods)} failed")
        routes.update(dict.fromkeys(methods, route))
    return ref, routes


def faulty_query(ref: Path, out: Path, burst_start: int, burst: int, seed: int = 0) -> dict:
    """Write the re-exposed query with a fault burst; the plan of what was injected where."""
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True)
    files = sorted(ref.glob("frame_*.png"))
    plan: dict[str, str] = {}
    for i, f in enumerate(files):
        img = cv2.imread(str(f), cv2.IMREAD_COLOR).astype(np.float32)
        img = np.clip(img * 0.85 + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
        name = f"frame_{i:06d}.png"
        kind = FAULTS[(i - burst_start) % len(FAULTS)] if 0 <= i - burst_start < burst else ""
        if kind:
            plan[name] = kind
        if kind == "drop":
            continue
        if kind == "black":
            img = np.zeros_like(img)
        elif kind == "overexposed":
            img = np.clip(img.astype(np.int32) * 6 + 80, 0, 255).astype(np.uint8)
        elif kind == "resized":
            img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2))
        _, buf = cv2.imencode(".png", img)
        data = buf.tobytes()
        if kind == "corrupt":
            data = data[: len(data) // 3]
        (out / name).write_bytes(data)
        if kind == "duplicate":
            (out / f"frame_{i:06d}_dup.png").write_bytes(data)
    return {"burst_start": burst_start, "burst_end": burst_start + burst, "faults": plan}


def faulty_video(ref: Path, out: Path, burst_start: int, burst: int, seed: int = 0) -> dict:
    """The same re-exposed query as an MJPG AVI with a burst of :data:`VIDEO_FAULTS`: a dropped
    frame is not written (the positions after it move up), a duplicate is written twice, a
    corrupt frame has the middle of its JPEG data zeroed in the file. The plan gives, per video
    position, the true reference index and the fault, and the reference indices dropped."""
    rng = np.random.default_rng(seed)
    files = sorted(ref.glob("frame_*.png"))
    first = cv2.imread(str(files[0]), cv2.IMREAD_COLOR)
    h, w = first.shape[:2]
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (w, h))
    truth: list[int] = []
    faults: list[str] = []
    dropped: list[int] = []
    for i, f in enumerate(files):
        img = cv2.imread(str(f), cv2.IMREAD_COLOR).astype(np.float32)
        img = np.clip(img * 0.85 + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
        in_burst = 0 <= i - burst_start < burst
        kind = VIDEO_FAULTS[(i - burst_start) % len(VIDEO_FAULTS)] if in_burst else ""
        if kind == "drop":
            dropped.append(i)
            continue
        if kind == "black":
            img = np.zeros_like(img)
        elif kind == "overexposed":
            img = np.clip(img.astype(np.int32) * 6 + 80, 0, 255).astype(np.uint8)
        for _ in range(2 if kind == "duplicate" else 1):
            writer.write(img)
            truth.append(i)
            faults.append(kind)
    writer.release()
    data = bytearray(out.read_bytes())
    starts = [m.start() for m in re.finditer(rb"\xff\xd8\xff", bytes(data))]
    ends = [*starts[1:], len(data)]
    if len(starts) != len(truth):
        raise RuntimeError(f"{out}: {len(starts)} JPEG frames in the file, {len(truth)} written")
    for pos, kind in enumerate(faults):
        if kind == "corrupt":
            a, b = starts[pos], ends[pos]
            data[a + (b - a) // 3 : a + 2 * (b - a) // 3] = bytes(2 * (b - a) // 3 - (b - a) // 3)
    out.write_bytes(bytes(data))
    positions = [p for p, k in enumerate(faults) if k]
    return {
        "burst_start": positions[0],
        "burst_end": positions[-1] + 1,
        "truth": truth,
        "faults": faults,
        "dropped": dropped,
    }


def score_video(records: list[dict], plan: dict, tolerance: int) -> dict:
    """:func:`score` for the video query: indices are video positions."""
    truth, faults = plan["truth"], plan["faults"]
    wrong_index = [
        r for r in records
        if not 0 <= r["query"] < len(truth) or not str(r["name"]).endswith(f"#{r['query']}")
    ]  # fmt: skip
    reported = {r["query"] for r in records}
    lost = [p for p, k in enumerate(faults) if k != "corrupt" and p not in reported]

    def correct(r: dict) -> bool:
        ref = r["reference"]
        return ref is not None and abs(int(ref) - truth[r["query"]]) <= tolerance

    bad_ids = {id(r) for r in wrong_index}
    clean = [r for r in records if id(r) not in bad_ids and not faults[r["query"]]]
    before = [correct(r) for r in clean if r["query"] < plan["burst_start"]]
    after = sorted((r for r in clean if r["query"] >= plan["burst_end"]), key=lambda r: r["query"])
    recovery = next((r["query"] - plan["burst_end"] for r in after if correct(r)), None)
    return _summary(records, wrong_index, lost, before, [correct(r) for r in after], recovery)


def _summary(records: list, wrong: list, lost: list, before: list, after: list, recovery) -> dict:
    """One matcher's row: counts, the correct share before and after the burst, the recovery."""
    return {
        "records": len(records),
        "wrong_index": len(wrong),
        "lost_frames": len(lost),
        "correct_before": round(float(np.mean(before)), 3) if before else None,
        "correct_after": round(float(np.mean(after)), 3) if after else None,
        "recovery_frames": recovery,
        "frames_after_burst": len(after),
    }


def localize(route: Path, query: Path, method: str, out: Path) -> tuple[int, list[dict], str]:
    """``tubeloc localize ... --skip-bad-frames`` in this process: exit code, records, stderr."""
    from tubeloc.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["localize", str(route), str(query), "--method", method, "--skip-bad-frames",
                     "--out", str(out), "--overwrite"])  # fmt: skip
    records = []
    if out.is_file():
        records = [json.loads(line) for line in out.read_text().splitlines() if line.strip()]
    return code, records, err.getvalue()


def score(records: list[dict], query: Path, plan: dict, tolerance: int) -> dict:
    """The checks and the recovery of one matcher's output (see the module docstring)."""
    from tubeloc.io.frames import IMAGE_EXTENSIONS, natural_key

    files = sorted(
        (p.name for p in query.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS),
        key=natural_key,
    )
    position = {name: i for i, name in enumerate(files)}
    wrong_index = [r for r in records if position.get(r["name"]) != r["query"]]
    bad = {n for n, k in plan["faults"].items() if k in ("corrupt", "resized")}
    readable = [n for n in files if n not in bad]
    reported = {r["name"] for r in records}
    lost = [n for n in readable if n not in reported]
    end = plan["burst_end"]

    def truth(name: str) -> int:
        match = NAME.match(name)
        assert match is not None
        return int(match.group(1))

    def correct(r: dict) -> bool:
        return (
            r["reference"] is not None and abs(int(r["reference"]) - truth(r["name"])) <= tolerance
        )

    clean = [r for r in records if plan["faults"].get(r["name"]) is None]
    before = [correct(r) for r in clean if truth(r["name"]) < plan["burst_start"]]
    after = [r for r in clean if truth(r["name"]) >= end]
    after.sort(key=lambda r: truth(r["name"]))
    recovery = next((truth(r["name"]) - end for r in after if correct(r)), None)
    return _summary(records, wrong_index, lost, before, [correct(r) for r in after], recovery)


def run(root: Path, length: float | None, burst: int, tolerance: int) -> dict[str, dict]:
    from tubeloc.match import MATCHERS

    ref, routes = make_route(root, length)
    n = len(list(ref.glob("frame_*.png")))
    start = n // 3
    plan = faulty_query(ref, root / "query", start, burst)
    video = root / "query.avi"
    vplan = faulty_video(ref, video, start, burst)
    results: dict[str, dict] = {}
    video_results: dict[str, dict] = {}

    def one(method: str, query: Path, out: Path, scorer) -> dict:
        t0 = time.perf_counter()
        code, records, err = localize(routes[method], query, method, out)
        res = {"exit_code": code, "traceback": "Traceback" in err, **scorer(records)}
        res["seconds"] = round(time.perf_counter() - t0, 2)
        return res

    for method in MATCHERS.names():
        results[method] = one(method, root / "query", root / f"{method}.jsonl",
                              lambda r: score(r, root / "query", plan, tolerance))  # fmt: skip
        video_results[method] = one(method, video, root / f"{method}.video.jsonl",
                                    lambda r: score_video(r, vplan, tolerance))  # fmt: skip
    return {"frames": n, "plan": plan, "matchers": results, "video_plan": vplan,
            "video": video_results}  # type: ignore[dict-item]  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--length", type=float, default=120.0, help="route length in m (tiny: 60)")
    ap.add_argument("--burst", type=int, default=12, help="faulty frames in a row")
    ap.add_argument("--tolerance", type=int, default=5, help="frames counted as correct")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="stream_faults.") as tmp:
        out = run(Path(tmp), args.length, args.burst, args.tolerance)
    print(f"{out['frames']} frames, burst of {args.burst} at {out['plan']['burst_start']}")
    print(f"{'matcher':14s} exit  index-errs lost  before  after  recovery-frames")
    for name, r in out["matchers"].items():
        before, after = r["correct_before"], r["correct_after"]
        print(f"{name:14s} {r['exit_code']:4d}  {r['wrong_index']:10d} {r['lost_frames']:4d}  "
              f"{before!s:6s}  {after!s:5s}  {r['recovery_frames']}")  # fmt: skip
    print(f"video (MJPG AVI), burst of {args.burst} at position {out['video_plan']['burst_start']}")
    for name, r in out["video"].items():
        before, after = r["correct_before"], r["correct_after"]
        print(f"{name:14s} {r['exit_code']:4d}  {r['wrong_index']:10d} {r['lost_frames']:4d}  "
              f"{before!s:6s}  {after!s:5s}  {r['recovery_frames']}")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    bad = [
        n
        for part in ("matchers", "video")
        for n, r in out[part].items()
        if r["exit_code"] or r["recovery_frames"] is None
    ]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
