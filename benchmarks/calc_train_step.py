"""Time of one CALC training step (batch 16, one thread): torch's LRN vs. our ``ChannelLRN``.

The baseline is the encoder with ``torch.nn.LocalResponseNorm`` (a padded 3-D average pool),
plain memory layout and the per-tensor Adam loop; the variants swap in the banded-convolution
LRN (:class:`tubeloc.nn.calc.ChannelLRN`), channels-last activations and the fused Adam kernel,
one at a time and together (what ``tubeloc train descriptor`` uses). Each step is forward,
squared-distance loss to a HOG-sized target, backward and the optimizer update on the same
random batch; medians over repeats after a warm-up, all in one run. Run::

    .venv/bin/python benchmarks/calc_train_step.py [--repeats 10] [--batch 16] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from _common import command_line, emit, header, median_ms, single_thread, table

VARIANTS = {
    "baseline: torch LRN, plain layout, Adam loop": (False, False, False),
    "ChannelLRN": (True, False, False),
    "ChannelLRN + channels-last": (True, True, False),
    "ChannelLRN + channels-last + fused Adam (training default)": (True, True, True),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--out", type=Path, default=None, help="also write the markdown table here")
    args = ap.parse_args(argv)
    single_thread()
    import torch

    from tubeloc.nn.calc import HOG_DIM, CalcAutoencoder

    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    x0 = torch.rand(args.batch, 1, 120, 160, generator=gen)
    y = torch.rand(args.batch, HOG_DIM, generator=gen)
    rows = []
    base = float("nan")
    for name, (band, channels_last, fused) in VARIANTS.items():
        torch.manual_seed(0)
        model = CalcAutoencoder()
        if not band:
            lrn = torch.nn.LocalResponseNorm
            model.encoder.norm1 = lrn(5, alpha=1e-4, beta=0.75, k=1.0)  # type: ignore[assignment]
            model.encoder.norm2 = lrn(5, alpha=1e-4, beta=0.75, k=1.0)  # type: ignore[assignment]
        x = x0
        if channels_last:
            model = model.to(memory_format=torch.channels_last)
            x = x0.contiguous(memory_format=torch.channels_last)
        opt = torch.optim.Adam(model.parameters(), lr=3e-4, fused=fused, foreach=False)

        def step(model: CalcAutoencoder = model, opt: torch.optim.Adam = opt, x=x) -> None:
            loss = 0.5 * ((model(x) - y) ** 2).sum(dim=1).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        ms = median_ms(step, args.repeats, warmup=2)
        if not band and not channels_last and not fused:
            base = ms
        rows.append([name, ms, base / ms])
    text = header(
        f"CALC training step, batch {args.batch}, one thread (ms per step, median)",
        command_line("calc_train_step.py", argv),
    )
    text += "\n" + table(["variant", "ms / step", "speed-up vs. baseline"], rows) + "\n"
    return emit(text, args.out)


if __name__ == "__main__":
    sys.exit(main())
