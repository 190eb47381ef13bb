"""The HTML report: structure, self-containedness, escaping, and (marked ``browser``) that a
headless Chromium loads it and shows the metrics table."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest

from tubeloc.errors import DataError, OutputExistsError
from tubeloc.eval import metrics as M
from tubeloc.eval.report import write_report
from tubeloc.io.groundtruth import synchronized

NASTY = 'nn <script>alert("x")</script> & co'


@pytest.fixture
def metrics(rng) -> dict:
    n = 30
    gt = synchronized(n, n)
    methods = {}
    for i, name in enumerate(("fmpr", "seqslam", NASTY)):
        rep = np.arange(n)
        bad = rng.random(n) < 0.2 * (i + 1)
        rep[bad] = rng.integers(0, n, bad.sum())
        cand = np.stack([rep, (rep + 1) % n, (rep + 2) % n], axis=1) if i == 2 else None
        m = M.evaluate_method(rep, rng.random(n), gt, [5, 15], candidates=cand)
        m["ms_per_frame"] = {"median": 1.5 + i, "extract": 1.0, "match": 0.5 + i}
        m["config"] = {"descriptor": "hog", "note": "<b>bold</b>"}
        methods[name] = m
    return {
        "dataset": {"name": "synthetic <route>", "query": "q/", "reference": "r/"},
        "n_query": n,
        "n_reference": n,
        "tolerances": [5, 15],
        "methods": methods,
    }


@pytest.fixture
def images(tmp_path, rng) -> dict[str, Path]:
    out = {}
    for caption, ext in (("Matches <tol 5>", ".png"), ("Example pairs", ".jpg")):
        ok, data = cv2.imencode(ext, rng.integers(0, 255, (40, 50, 3), dtype=np.uint8))
        assert ok
        path = tmp_path / f"img{len(out)}{ext}"
        path.write_bytes(data.tobytes())
        out[caption] = path
    return out


VERSIONS = {"tubeloc": "0.1.0", "python": "3.11.2", "numpy": "2.4", "opencv": "4.14"}


def _write(tmp_path, metrics, images, **kw) -> Path:
    return write_report(
        tmp_path / "report.html",
        title="tubeloc eval <synthetic>",
        metrics=metrics,
        images=images,
        config={"seed": 0, "out": "<dir>"},
        versions=VERSIONS,
        **kw,
    )


class _Collector(HTMLParser):
    """Tags, attributes and the text of the metrics table's body rows."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.rows: list[list[str]] = []
        self.header_text: list[str] = []
        self._table = self._body = self._head = False
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "table" and a.get("id") == "metrics":
            self._table = True
        elif self._table and tag == "tbody":
            self._body = True
        elif self._table and tag == "thead":
            self._head = True
        elif self._body and tag == "tr":
            self.rows.append([])
        elif self._body and tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag == "table":
            self._table = self._body = self._head = False
        elif tag == "thead":
            self._head = False
        elif self._body and tag in ("td", "th") and self._cell is not None:
            self.rows[-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        elif self._head:
            self.header_text.append(data)


def _parse(text: str) -> _Collector:
    c = _Collector()
    c.feed(text)
    c.close()
    return c


# method + 7 metrics x 2 tolerances + R@1/5/10 + 3 timings
N_COLS = 1 + 14 + 3 + 3


def test_report_structure(tmp_path, metrics, images):
    path = _write(tmp_path, metrics, images)
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    doc = _parse(text)
    assert [r[0] for r in doc.rows] == list(metrics["methods"])
    n_cols = {len(r) for r in doc.rows}
    assert n_cols == {N_COLS}
    fmpr = doc.rows[0]
    assert fmpr[1] == f"{metrics['methods']['fmpr']['precision_at_full_recall']['5']:.3f}"
    assert fmpr[15:18] == ["–", "–", "–"]  # no candidates -> no Recall@K
    assert doc.rows[2][15] == f"{metrics['methods'][NASTY]['recall_at_k']['1']:.3f}"
    header = " ".join(doc.header_text)
    for label in (
        "P@R=1",
        "F1max (B)",
        "AUC (B)",
        "R@100P (C)",
        "F1max (C)",
        "AUC (C)",
        "± 5",
        "± 15",
        "@1",
        "@5",
        "@10",
        "median",
        "extract",
        "match",
    ):
        assert label in header, label
    assert "(A)" in text and "(B)" in text and "(C)" in text  # the conventions legend
    for section in ("dataset", "results", "plots", "config", "versions"):
        assert ("section", {"id": section}) in doc.tags
    figures = [t for t, _ in doc.tags if t == "figcaption"]
    assert len(figures) == len(images)
    for key, value in VERSIONS.items():
        assert f"{key}: {value}" in text


def test_report_is_self_contained(tmp_path, metrics, images):
    text = _write(tmp_path, metrics, images).read_text(encoding="utf-8")
    assert not re.search(r"""(?:src|href)\s*=\s*["']?\s*(?:https?:|//|file:)""", text, re.I)
    assert "url(" not in text and "@import" not in text
    doc = _parse(text)
    assert not [t for t, _ in doc.tags if t in ("script", "link", "iframe", "object")]
    srcs = [a["src"] for t, a in doc.tags if t == "img"]
    assert len(srcs) == len(images)
    for src, path in zip(srcs, images.values(), strict=True):
        mime = "image/png" if path.suffix == ".png" else "image/jpeg"
        prefix = f"data:{mime};base64,"
        assert src.startswith(prefix)
        assert base64.b64decode(src[len(prefix) :]) == path.read_bytes()


def test_report_escapes_everything(tmp_path, metrics, images):
    text = _write(tmp_path, metrics, images).read_text(encoding="utf-8")
    assert "<script>" not in text and "<b>bold</b>" not in text and "<route>" not in text
    assert "&lt;script&gt;" in text and "&lt;b&gt;bold&lt;/b&gt;" in text
    assert "<title>tubeloc eval &lt;synthetic&gt;</title>" in text
    assert 'alt="Matches &lt;tol 5&gt;"' in text


def test_best_value_is_highlighted(tmp_path, metrics, images):
    text = _write(tmp_path, metrics, images).read_text(encoding="utf-8")
    # median ms/frame: 1.5 (fmpr) is the lowest; extract is 1.0 everywhere (nothing to single out)
    assert '<td class="best">1.50</td>' in text
    assert '<td class="best">1.00</td>' not in text


def test_missing_values_and_extra_methods(tmp_path, images):
    metrics = {"dataset": {}, "methods": {"bare": {}, "half": {"auc": {"5": 0.5}}}}
    text = _write(tmp_path, metrics, {}).read_text(encoding="utf-8")
    doc = _parse(text)
    assert doc.rows[0][0] == "bare" and set(doc.rows[0][1:]) == {"–"}
    assert "0.500" in doc.rows[1]
    assert ("section", {"id": "plots"}) not in doc.tags


def test_overwrite_and_bad_input(tmp_path, metrics, images):
    path = _write(tmp_path, metrics, images)
    with pytest.raises(OutputExistsError):
        _write(tmp_path, metrics, images)
    _write(tmp_path, metrics, images, overwrite=True)
    assert path.is_file() and not list(tmp_path.glob(".tmp-*"))
    with pytest.raises(DataError, match="cannot be read"):
        _write(tmp_path, metrics, {"gone": tmp_path / "missing.png"}, overwrite=True)
    (tmp_path / "fake.png").write_text("not an image")
    with pytest.raises(DataError, match="neither PNG nor JPEG"):
        _write(tmp_path, metrics, {"fake": tmp_path / "fake.png"}, overwrite=True)
    with pytest.raises(ValueError, match="methods"):
        _write(tmp_path, {"dataset": {}}, {}, overwrite=True)


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").is_file() else None


@pytest.mark.browser
def test_report_renders_in_headless_chromium(tmp_path, metrics, images):
    browser = _chromium()
    if browser is None:
        pytest.skip("no chromium binary found (apt-get install -y chromium)")
    path = _write(tmp_path, metrics, images)
    base = [
        browser,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={tmp_path / 'profile'}",
    ]
    url = path.resolve().as_uri()
    dom = subprocess.run(
        [*base, "--dump-dom", url], capture_output=True, text=True, timeout=120, check=True
    ).stdout
    doc = _parse(dom)
    assert [r[0] for r in doc.rows] == list(metrics["methods"])
    assert all(len(r) == N_COLS for r in doc.rows)
    assert "&lt;script&gt;" in dom and "<script>" not in dom
    shot = tmp_path / "shot.png"
    subprocess.run(
        [*base, "--window-size=1280,900", f"--screenshot={shot}", url],
        capture_output=True,
        timeout=120,
        check=True,
    )
    img = cv2.imread(str(shot), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (900, 1280)
    assert img.std() > 5  # something was drawn, not a blank page
