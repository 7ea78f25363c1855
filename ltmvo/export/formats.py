"""Writing a model's streaming step as an ONNX or TorchScript file, and reading it back as a runner.

Each file carries, beside the graph, the JSON the runner needs (:func:`step_metadata`): the variant,
the image size, the snippet length and the step's named inputs and outputs. ONNX keeps it in the
model's ``metadata_props`` under ``"ltmvo"``, TorchScript in the archive's extra file
``ltmvo.json``. The graphs have fixed shapes: batch 1 at the model's image size.
"""

from __future__ import annotations

import io
import json
import os
import warnings
import zipfile
from pathlib import Path
from typing import Any

import torch

from ltmvo.errors import LtmvoError
from ltmvo.export.runner import ModuleBackend, OnnxBackend, StepRunner
from ltmvo.export.steps import StreamingStep, build_step, input_names, output_names
from ltmvo.files import atomic_write
from ltmvo.nn.vo_model import VOModel

__all__ = ["FORMATS", "ExportError", "eager_runner", "export_step", "load_runner", "step_metadata", "to_bytes"]

FORMATS = ("onnx", "torchscript")
METADATA_KEY = "ltmvo"
_EXTRA_FILE = "ltmvo.json"
_FORMAT_VERSION = 1
_OPSET = 17


class ExportError(LtmvoError):
    """A step cannot be exported, or an exported file cannot be read back."""


def step_metadata(step: StreamingStep, snippet_length: int) -> dict[str, Any]:
    """The step's signature with the snippet length and a format version, JSON-ready."""
    return {"format_version": _FORMAT_VERSION, "snippet_length": int(snippet_length), **step.signature()}


def to_bytes(step: StreamingStep, fmt: str, metadata: dict[str, Any]) -> bytes:
    """The file's bytes: ``fmt`` ``"onnx"`` (opset 17) or ``"torchscript"`` (a traced module)."""
    if fmt not in FORMATS:
        raise ExportError(f"format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    step.eval()
    example = step.example_inputs()
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        # the legacy exporters warn about their own deprecation and about traced Python values
        # (shape checks, the state's layout) that are constant for fixed shapes, as intended here
        warnings.simplefilter("ignore")
        if fmt == "onnx":
            import onnx  # the optional dependency group "export"

            # the TorchScript-based exporter: the dynamo one needs onnxscript besides onnx, and a
            # fixed-shape step with no data-dependent control flow traces exactly
            torch.onnx.export(
                step,
                example,
                buffer,
                dynamo=False,
                input_names=list(step.inputs),
                output_names=list(step.outputs),
                opset_version=_OPSET,
            )
            model = onnx.load_from_string(buffer.getvalue())
            model.metadata_props.add(key=METADATA_KEY, value=json.dumps(metadata))
            return model.SerializeToString()
        traced = torch.jit.trace(step, example, check_trace=False)
        torch.jit.save(traced, buffer, _extra_files={_EXTRA_FILE: json.dumps(metadata)})
        return buffer.getvalue()


def export_step(
    model: VOModel, path: str | os.PathLike[str], fmt: str, *, image_size: tuple[int, int], snippet_length: int
) -> Path:
    """Write ``model``'s streaming step to ``path`` (atomically) in format ``fmt``.

    Args:
        model: the networks (put in eval mode).
        path: the file to write.
        fmt: ``"onnx"`` or ``"torchscript"``.
        image_size: ``(H, W)`` of the frames the step takes.
        snippet_length: N, the training snippet length (the two-layer window).

    Returns:
        the path written.
    """
    step = build_step(model, image_size)
    data = to_bytes(step, fmt, step_metadata(step, snippet_length))
    return atomic_write(path, data)


def eager_runner(model: VOModel, *, image_size: tuple[int, int], snippet_length: int) -> StepRunner:
    """A :class:`StepRunner` on ``model``'s step module in PyTorch, the reference of the exported files."""
    step = build_step(model, image_size)
    return StepRunner(
        ModuleBackend(step, step.inputs, step.outputs), step_metadata(step, snippet_length), snippet_length
    )


def load_runner(path: str | os.PathLike[str], *, threads: int = 1) -> StepRunner:
    """A :class:`StepRunner` on an exported file: onnxruntime for ONNX, ``torch.jit.load`` for TorchScript.

    Args:
        path: a file written by :func:`export_step` (the format is told by its content).
        threads: onnxruntime's intra-op threads (TorchScript runs with torch's setting).

    Raises:
        ExportError: a missing file, one that is no exported step (a training checkpoint
            included), or one without the runner's metadata.
    """
    path = Path(path)
    if not path.is_file():
        raise ExportError(f"{path}: no such file")
    if zipfile.is_zipfile(path):  # a TorchScript archive
        files = {_EXTRA_FILE: ""}
        with warnings.catch_warnings():
            # TorchScript is deprecated in favour of torch.export, whose files a runtime without
            # Python cannot run; the format is kept for C++ deployment (libtorch)
            warnings.simplefilter("ignore", DeprecationWarning)
            try:
                module = torch.jit.load(str(path), map_location="cpu", _extra_files=files)
            except RuntimeError as error:  # another zip archive, e.g. a training checkpoint
                detail = str(error).strip().splitlines()[0]
                raise ExportError(
                    f"{path}: a zip archive but not a TorchScript step ({detail}); export a checkpoint first "
                    "with python -m ltmvo.export"
                ) from None
        metadata = _metadata(path, files[_EXTRA_FILE])
        return StepRunner(
            ModuleBackend(module, input_names(metadata), output_names(metadata)), metadata, metadata["snippet_length"]
        )
    try:
        backend = OnnxBackend(str(path), threads=threads)
    except ImportError:
        raise
    except Exception as error:  # onnxruntime's own exception types are not part of its API
        raise ExportError(f"{path}: neither a TorchScript archive nor a readable ONNX file ({error})") from None
    metadata = _metadata(path, backend.session.get_modelmeta().custom_metadata_map.get(METADATA_KEY, ""))
    return StepRunner(backend, metadata, metadata["snippet_length"])


def _metadata(path: Path, text: str | bytes) -> dict[str, Any]:
    try:
        metadata = json.loads(text)
    except ValueError:
        metadata = None
    if not isinstance(metadata, dict) or metadata.get("format_version") != _FORMAT_VERSION:
        raise ExportError(
            f"{path}: not an exported ltmvo step (no {METADATA_KEY!r} metadata of version {_FORMAT_VERSION})"
        )
    return metadata
