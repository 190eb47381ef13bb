"""Every loader, on generated bad inputs: a valid object or tubeloc's own error, nothing else.

The inputs come from ``fuzzcases.py`` (shared with ``benchmarks/fuzz.py``, which runs >= 10 000
per loader): mutated files of every format tubeloc reads (bit flips, truncations, header fields
declaring absurd sizes, inserted and deleted bytes), structured values with wrong types, extreme
numbers, NaN, byte-order marks and invalid UTF-8, and command-line option values. CI runs the
``robustness-ci`` hypothesis profile: derandomized (the same inputs every run), a few seconds per
loader. The unpickler is replaced by a tripwire for every input.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hypothesis import given

sys.path.insert(0, str(Path(__file__).parent))  # fuzzcases.py, shared with benchmarks/fuzz.py
import fuzzcases as fc

LOADERS = fc.loaders()


@pytest.mark.parametrize("loader", LOADERS, ids=[x.name for x in LOADERS])
def test_loader_returns_or_raises_its_own_error(loader, tmp_path: Path) -> None:
    seen: dict[str, int] = {}

    @fc.CI
    @given(loader.inputs)
    def check(value) -> None:
        kind, exc = fc.outcome(loader, tmp_path, value)
        seen[kind] = seen.get(kind, 0) + 1
        if kind in ("other", "unpickled"):
            raise AssertionError(f"{loader.name}: {kind}: {exc!r}") from exc
        if kind == "clean":
            assert "\n" not in str(exc), f"a multi-line message: {exc}"

    check()
    assert seen.get("clean", 0) > 0, "no bad input was generated"  # the suite can fail


def test_tripwire_catches_an_unpickling_loader(tmp_path: Path) -> None:
    import numpy as np

    def unsafe(work: Path, data: bytes):
        p = work / "x.npy"
        p.write_bytes(data)
        return np.load(p, allow_pickle=True)

    payload = fc.npy_seeds()[3]  # an object array holding a payload
    kind, _ = fc.outcome(fc.Loader("unsafe", fc.npy_inputs, unsafe), tmp_path, payload)
    assert kind == "unpickled"


@pytest.fixture(scope="module")
def traversals(tmp_path_factory) -> Path:
    import cv2
    import numpy as np

    root = tmp_path_factory.mktemp("trav")
    rng = np.random.default_rng(0)
    for name, n in (("ref", fc.N_REF), ("query", fc.N_QUERY)):
        (root / name).mkdir()
        for i in range(n):
            cv2.imwrite(str(root / name / f"{i:03d}.png"), rng.integers(0, 255, (24, 32), np.uint8))
    return root


@pytest.mark.parametrize("ext", [".csv", ".json", ".npy"])
def test_eval_cli_on_generated_ground_truth(traversals: Path, tmp_path: Path, ext: str) -> None:
    """End to end: ``tubeloc eval --gt FILE`` exits 0, or 1/2 with one line naming the file
    (a leaked ValueError would print a message without it)."""
    import contextlib
    import io

    from hypothesis import settings

    from tubeloc.cli import main

    inputs = {".csv": fc.gt_csv_inputs, ".json": fc.gt_vprbench_inputs, ".npy": fc.npy_inputs}
    runs = [0]

    @settings(fc.CI, max_examples=6)
    @given(inputs[ext])
    def check(data: bytes) -> None:
        runs[0] += 1
        gt = tmp_path / f"gt{ext}"
        gt.write_bytes(data)
        err = io.StringIO()
        argv = ["eval", "--reference", str(traversals / "ref"), "--query",
                str(traversals / "query"), "--gt", str(gt), "--methods", "nn", "--no-plots",
                "--out", str(tmp_path / f"ev{runs[0]}"), "-q"]  # fmt: skip
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(argv)
        lines = err.getvalue().strip().splitlines()
        if code:
            assert code in (1, 2) and len(lines) == 1, lines
            assert lines[0].startswith("tubeloc: error:") and f"gt{ext}" in lines[0], lines

    check()
