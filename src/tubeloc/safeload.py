"""Loading arrays and weights from files tubeloc did not write, without ever unpickling.

A pickle is a program: loading one runs whatever code its author put in it. Ground-truth
``.npy`` files, route maps, weights files and training checkpoints arrive from other teams and
other benchmarks, so every loader in tubeloc goes through this module:

* :func:`load_npy` reads ``.npy`` with ``allow_pickle=False``; an object array (VPR-Bench's
  ``ground_truth_new.npy`` is one) is refused with the one-liner that converts a file the user
  trusts to JSON, which tubeloc reads natively.
* :func:`torch_load` reads ``.pt`` files with ``torch.load(..., weights_only=True)``: tensors,
  numbers, strings and containers only; anything else is refused.
* :func:`check_onnx_external_data` refuses an ONNX model whose external-data tensors name files
  outside the model's own folder (checked before ONNX Runtime opens anything).

All raise :class:`~tubeloc.errors.DataError` naming the file, never another exception.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.errors import DataError

#: What a user runs, once, on an object-array ground-truth ``.npy`` they trust.
NPY_TO_JSON = (
    'python -c "import json, sys, numpy as np; a = np.load(sys.argv[1], allow_pickle=True); '
    'print(json.dumps([[int(q), np.atleast_1d(r).astype(int).tolist()] for q, r in a]))" '
    "FILE.npy > FILE.json"
)


def load_npy(path: str | Path, what: str = "array", mmap: bool = False) -> np.ndarray:
    """Read one ``.npy`` array without unpickling.

    Args:
        path: the file.
        what: what the file is for, for the message (``"ground truth"``).
        mmap: memory-map instead of reading (``mmap_mode="r"``).

    Returns:
        The array (numeric, boolean or fixed-width string dtype).

    Raises:
        DataError: missing, unreadable, not a ``.npy`` array, or an object array (pickled
            Python objects), naming the file.
    """
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{what} file not found: {p}")
    try:
        with p.open("rb") as fh:
            magic = fh.read(6)
    except OSError as exc:
        raise DataError(f"{p}: not a readable .npy {what} ({exc.strerror})") from None
    if magic != b"\x93NUMPY" and magic[:1] != b"\x80" and magic[:2] != b"PK":
        # np.load takes anything else for a pickle; say what the file is not instead
        detail = "an empty file" if not magic else "no .npy header"
        raise DataError(f"{p}: not a .npy {what} ({detail})")
    try:
        arr = np.load(p, allow_pickle=False, mmap_mode="r" if mmap else None)
    except ValueError as exc:
        text = str(exc)
        if "allow_pickle" in text or "Object arrays" in text or "Python objects" in text:
            raise DataError(
                f"{p}: this {what} .npy holds pickled Python objects; tubeloc never unpickles "
                f"data files (a pickle can run code). If you trust the file, convert it once: "
                f"{NPY_TO_JSON}"
            ) from None
        raise DataError(f"{p}: not a readable .npy {what} ({exc})") from None
    except Exception as exc:  # a corrupt header: numpy raises EOF, OS, tokenizer, syntax errors
        first = (str(exc).strip().splitlines() or [""])[0][:160]
        raise DataError(
            f"{p}: not a readable .npy {what} ({exc.__class__.__name__}: {first})"
        ) from None
    if not isinstance(arr, np.ndarray):  # an .npz archive behind a .npy name
        raise DataError(f"{p}: not a single .npy array ({type(arr).__name__})")
    if arr.dtype.hasobject:
        raise DataError(f"{p}: {what} has an object dtype; tubeloc never unpickles data files")
    return arr


def torch_load(path: str | Path, what: str = "weights") -> Any:
    """``torch.load(path, map_location="cpu", weights_only=True)`` with one error type.

    ``weights_only=True`` restricts the unpickler to tensors, numbers, strings and plain
    containers: a file that needs any other class (a planted payload, a pickled module) is
    refused instead of run.

    Raises:
        DataError: missing, truncated, not a torch file, or holding objects beyond weights,
            naming the file.
    """
    import torch

    p = Path(path)
    if not p.is_file():
        raise DataError(f"{what} file not found: {p}")
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds on a corrupt or hostile file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        detail = f"{exc.__class__.__name__}: {first}"[:200]
        raise DataError(
            f"{p}: unreadable {what}: not a torch file, or it holds objects beyond tensors and "
            f"plain values (loaded with weights_only=True; {detail})"
        ) from None


def check_onnx_external_data(path: str | Path) -> None:
    """Refuse an ONNX model whose tensors read files outside the model's own folder.

    An ONNX file may keep large tensors in "external data" files named by a ``location`` entry;
    ONNX Runtime opens them relative to the model. A model from elsewhere could name
    ``/etc/shadow`` or ``../../secret.bin`` and so read (and, through the network's outputs,
    reveal) any file the user can read. This reads the model's structure only (no tensor data)
    and checks every tensor's location: relative, and inside the model's folder once symbolic
    links are resolved. Called before any ONNX Runtime session is created from a path.

    Raises:
        DataError: not an ONNX model, or a location outside the model's folder, naming the
            file, the tensor and the location.
    """
    import onnx

    p = Path(path)
    try:
        model = onnx.load(str(p), load_external_data=False)
    except Exception as exc:  # protobuf raises its own types on a corrupt file
        first = (str(exc).strip().splitlines() or [""])[0][:160]
        raise DataError(
            f"{p}: not a loadable ONNX model ({exc.__class__.__name__}: {first})"
        ) from None
    folder = p.resolve().parent
    for tensor in _onnx_tensors(model):
        if tensor.data_location != onnx.TensorProto.EXTERNAL:
            continue
        entries = {e.key: e.value for e in tensor.external_data}
        location = entries.get("location", "")
        if not isinstance(location, str) or "\x00" in location:  # invalid UTF-8 or a NUL
            raise DataError(
                f"{p}: tensor {tensor.name!r} names an unusable external-data location "
                f"{location!r}"[:300]
            )
        try:
            target = (folder / location).resolve()
        except (OSError, RuntimeError):  # a symbolic-link loop
            target = Path("/")
        if not location or Path(location).is_absolute() or not target.is_relative_to(folder):
            raise DataError(
                f"{p}: tensor {tensor.name!r} reads external data from {location!r}, outside "
                f"the model's folder {folder}; refused (copy the data next to the model)"
            )


def _onnx_tensors(model: Any) -> Any:
    """Every tensor of an ONNX model: initializers, sparse initializers and attribute tensors,
    in the main graph, every subgraph and every local function."""
    graphs = [model.graph]
    nodes = [n for f in model.functions for n in f.node]
    while graphs or nodes:
        if graphs:
            g = graphs.pop()
            yield from g.initializer
            for sparse in g.sparse_initializer:
                yield sparse.values
                yield sparse.indices
            nodes.extend(g.node)
            continue
        node = nodes.pop()
        for attr in node.attribute:
            if attr.HasField("t"):
                yield attr.t
            yield from attr.tensors
            if attr.HasField("g"):
                graphs.append(attr.g)
            graphs.extend(attr.graphs)
