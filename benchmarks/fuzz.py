"""Fuzz every loader: >= 10 000 generated bad inputs each, counted by outcome (issue 12).

The inputs and loaders are those of the CI suite (``tests/robustness/fuzzcases.py``: mutated files
of every format tubeloc reads, structured values with wrong types and extreme numbers, option
values), driven by hypothesis without shrinking. Per loader it counts inputs that loaded
(*valid*), that were refused with tubeloc's own error (*clean errors*) and anything else (*other
exceptions*, including a call of the unpickler: must be 0). Run::

    nice -n 10 .venv/bin/python benchmarks/fuzz.py [--examples 10000] [--only CSV] [--seed 0]

The exit status is 1 when any loader had another exception; the first few are printed.
"""

from __future__ import annotations

import argparse
import collections
import logging
import sys
import tempfile
import time
from pathlib import Path

from _common import REPO, command_line, emit, header, table


def _fuzzcases():
    sys.path.insert(0, str(REPO / "tests" / "robustness"))  # shared with the CI suite
    import fuzzcases

    return fuzzcases


def _fuzz(fc, loader, work, counts, faults, examples, seed_value, given, seed) -> None:
    """Run ``examples`` generated inputs of ``loader``, counting outcomes into ``counts``."""

    @fc.fuzz_settings(examples)
    @seed(seed_value)
    @given(loader.inputs)
    def run(value) -> None:
        kind, exc = fc.outcome(loader, work, value)
        counts[kind] += 1
        if kind in ("other", "unpickled") and len(faults) < 20:
            faults.append(f"{loader.name}: {exc!r} on {value!r}"[:600])

    run()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=10_000, help="inputs per loader")
    ap.add_argument("--only", default="", help="loaders whose name contains this text")
    ap.add_argument("--seed", type=int, default=0, help="hypothesis seed")
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args(argv)
    from hypothesis import given, seed

    fc = _fuzzcases()
    logging.disable(logging.WARNING)  # skipped-frame warnings, one per input
    rows, faults = [], []
    for loader in fc.loaders():
        if args.only.lower() not in loader.name.lower():
            continue
        counts: collections.Counter[str] = collections.Counter()
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            _fuzz(fc, loader, Path(tmp), counts, faults, args.examples, args.seed, given, seed)
            seconds = time.perf_counter() - t0
        other = counts["other"] + counts["unpickled"]
        rows.append(
            [loader.name, sum(counts.values()), counts["valid"], counts["clean"], other, seconds]
        )
        print(f"{rows[-1]}", file=sys.stderr, flush=True)
    head = ["loader", "inputs", "valid", "clean errors", "other exceptions", "seconds"]
    text = header("Fuzzing every loader", command_line("fuzz.py", argv)) + "\n"
    text += table(head, rows) + "\n"
    if faults:
        text += "\nOther exceptions (first ones):\n\n" + "\n".join(f"* {f}" for f in faults) + "\n"
    emit(text, args.out)
    return 1 if faults else 0


if __name__ == "__main__":
    sys.exit(main())
