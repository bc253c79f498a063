"""The trained decoder as an ONNX file, and an onnxruntime classifier that runs it online.

The file carries everything a consumer needs to build the model's input, in its metadata_props
(string keys, JSON values where structured): the input recipe (`walkit.input_spec`: kind, crop,
size, window), the class names in output order, the window length, the normalisation and the
preprocessing in words. `OnnxClassifier` reads them back, so `decoder online --onnx` needs no
checkpoint.

The graph is exported with torch's TorchScript-based exporter (`dynamo=False`): it works offline
with the `onnx` package alone, where the dynamo exporter (torch's default since 2.9) also needs
`onnxscript`. Input: "input", N×3×S×S float32 in [0, 1]; output: "logits", N×4 (softmax gives
the probabilities, as in `runtime.predict`).
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from walkit_data.atomic import atomic_path
from walkit_data.contracts import CLASS_NAMES
from walkit_data.decoder.data import InputSpec
from walkit_data.decoder.errors import DecoderError
from walkit_data.extras import installed, require

ONNX_FILE: Final = "decoder.onnx"
INPUT_NAME: Final = "input"
OUTPUT_NAME: Final = "logits"
OPSET: Final = 17
TOLERANCE: Final = 1e-4  # largest |onnxruntime − torch| logit accepted at export
METADATA_PREFIX: Final = "walkit."
FORMAT_VERSION: Final = "1"
NORMALISATION: Final = (
    "float32 N×3×S×S, RGB channel order, values in [0, 1]: the preprocessed ADD/DIF image "
    "quantised to uint8 (round(clip(x, 0, 1) × 255)) then divided by 255, as in training"
)
PREPROCESSING: Final = (
    "for each prediction take the last `window` camera frames used at the stride (every 2nd "
    "frame of a 30 Hz stream); ADD = their pixel sum, DIF = last minus first; crop to the "
    "reference region of interest (rows 60-450, cols 85-365 of a 480×480 frame, scaled to the "
    "frame's size) when crop is true; resize preserving the aspect ratio into S×S, centred, zero "
    "padding; scale ADD by 1/(255 × window), DIF as (x + 255)/510 (walkit_data.dataset.inputs."
    "preprocess); then the normalisation above"
)


def _require_onnx() -> Any:
    return require("onnx", "onnx", "exporting the decoder to ONNX")


def _require_onnxruntime() -> Any:
    return require("onnxruntime", "onnx", "running the decoder with onnxruntime")


def export_metadata(spec: InputSpec, payload: dict[str, Any], checkpoint: Path) -> dict[str, str]:
    """The metadata_props an exported decoder carries (all values strings)."""
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    options = payload.get("options", {})
    return {
        f"{METADATA_PREFIX}format_version": FORMAT_VERSION,
        f"{METADATA_PREFIX}input_spec": json.dumps(spec.as_dict(), sort_keys=True),
        f"{METADATA_PREFIX}input_name": INPUT_NAME,
        f"{METADATA_PREFIX}input_shape": json.dumps(["N", 3, spec.size, spec.size]),
        f"{METADATA_PREFIX}output_name": OUTPUT_NAME,
        f"{METADATA_PREFIX}output": "logits, one per class in class_names order; "
        "softmax gives the probabilities",
        f"{METADATA_PREFIX}class_names": json.dumps(list(CLASS_NAMES)),
        f"{METADATA_PREFIX}window_length": str(spec.window),
        f"{METADATA_PREFIX}normalisation": NORMALISATION,
        f"{METADATA_PREFIX}preprocessing": PREPROCESSING,
        f"{METADATA_PREFIX}model": str(options.get("model", "")),
        f"{METADATA_PREFIX}train_options": json.dumps(options, sort_keys=True, default=str),
        f"{METADATA_PREFIX}epoch": str(payload.get("epoch", "")),
        f"{METADATA_PREFIX}checkpoint_sha256": digest,
    }


def export_onnx(
    checkpoint: Path,
    target: Path,
    *,
    opset: int = OPSET,
    check_batch: int = 8,
    seed: int = 0,
) -> dict[str, Any]:
    """Write a checkpoint's model as ONNX with its preprocessing in the metadata.

    The file is written under a temporary name, checked (onnx.checker, and onnxruntime's
    logits against torch's on `check_batch` random inputs when onnxruntime is installed) and
    only then renamed into place: a file that would decode differently is never left behind.

    Args:
        checkpoint: a decoder checkpoint (results/checkpoints/best.pt).
        target: the .onnx file to write.
        opset: the ONNX opset.
        check_batch: random inputs of the export check.
        seed: seeds those inputs.

    Returns:
        What was written: path, metadata, opset, and the check's largest difference (None when
        onnxruntime is not installed).

    Raises:
        DecoderError: no or a bad checkpoint, the export fails, or onnxruntime's outputs differ
            from torch's by more than 1e-4.
        MissingExtraError: the `onnx` package is not installed.
    """
    onnx = _require_onnx()
    import torch

    from walkit_data.decoder.runtime import model_from_checkpoint

    model, spec, payload = model_from_checkpoint(checkpoint)
    metadata = export_metadata(spec, payload, checkpoint)
    rng = np.random.default_rng(seed)
    check = rng.random((max(check_batch, 1), 3, spec.size, spec.size), dtype=np.float32)
    with torch.no_grad():
        expected = model(torch.from_numpy(check)).numpy()
    max_diff: float | None = None
    with atomic_path(target) as tmp:
        try:
            with warnings.catch_warnings():
                # The TorchScript exporter is chosen on purpose (module docstring).
                warnings.simplefilter("ignore", DeprecationWarning)
                torch.onnx.export(
                    model,
                    (torch.zeros(1, 3, spec.size, spec.size),),
                    str(tmp),
                    input_names=[INPUT_NAME],
                    output_names=[OUTPUT_NAME],
                    dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
                    opset_version=opset,
                    dynamo=False,
                )
            proto = onnx.load(str(tmp))
            del proto.metadata_props[:]
            for key, value in metadata.items():
                entry = proto.metadata_props.add()
                entry.key, entry.value = key, value
            proto.doc_string = "walkit-data motion decoder; see the walkit.* metadata_props"
            onnx.checker.check_model(proto)
            onnx.save(proto, str(tmp))
        except DecoderError:
            raise
        except Exception as exc:  # the exporter raises many types; one line names the cause
            raise DecoderError(f"ONNX export failed: {exc}", path=checkpoint) from exc
        if installed("onnxruntime"):  # checked against torch where it can be
            got = OnnxClassifier(tmp, threads=1).logits(check)
            max_diff = float(np.max(np.abs(got - expected)))
            if not max_diff <= TOLERANCE:
                raise DecoderError(
                    f"onnxruntime's logits differ from torch's by {max_diff:.2e} "
                    f"(more than {TOLERANCE:g}); nothing written",
                    path=target,
                )
    return {
        "path": str(target),
        "format": "onnx",
        "opset": opset,
        "exporter": "torch.onnx.export(dynamo=False)",
        "torch": torch.__version__,
        "onnx": onnx.__version__,
        "check_max_abs_diff": max_diff,
        "metadata": metadata,
    }


@dataclass(frozen=True)
class OnnxInfo:
    """What an exported decoder says about itself (its walkit.* metadata)."""

    spec: InputSpec
    class_names: tuple[str, ...]
    metadata: dict[str, str]


def read_onnx_info(metadata: dict[str, str], path: Path) -> OnnxInfo:
    """The input recipe and class names of an exported decoder, checked.

    Raises:
        DecoderError: the metadata is missing or does not describe a walkit decoder.
    """
    try:
        spec = InputSpec(**json.loads(metadata[f"{METADATA_PREFIX}input_spec"]))
        names = tuple(json.loads(metadata[f"{METADATA_PREFIX}class_names"]))
    except KeyError as exc:
        raise DecoderError(
            f"not a walkit decoder export: metadata {exc.args[0]!r} missing "
            "(write it with `walkit-data decoder export`)",
            path=path,
        ) from exc
    except (ValueError, TypeError) as exc:
        raise DecoderError(f"malformed walkit metadata: {exc}", path=path) from exc
    if names != CLASS_NAMES:
        raise DecoderError(
            f"the model's classes {list(names)} are not this walkit-data's {list(CLASS_NAMES)}",
            path=path,
        )
    return OnnxInfo(spec, names, metadata)


class OnnxClassifier:
    """An exported decoder run by onnxruntime on the CPU.

    Args:
        path: the .onnx file (`walkit-data decoder export`).
        threads: onnxruntime intra-op threads (one inter-op thread: the graph is a chain).

    Attributes:
        info: its input recipe, class names and metadata.

    Raises:
        DecoderError: the file is missing, not loadable or not a walkit decoder export.
        MissingExtraError: onnxruntime is not installed.
    """

    def __init__(self, path: Path, *, threads: int = 2) -> None:
        ort = _require_onnxruntime()
        if not Path(path).is_file():
            raise DecoderError("no ONNX model: run `walkit-data decoder export` first", path=path)
        options = ort.SessionOptions()
        options.intra_op_num_threads = max(1, threads)
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        try:
            self.session = ort.InferenceSession(
                str(path), sess_options=options, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own untyped errors
            raise DecoderError(f"cannot load the ONNX model: {exc}", path=path) from exc
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        self.info = read_onnx_info(meta, Path(path))
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"OnnxClassifier(path={str(self.path)!r}, spec={self.info.spec})"

    @property
    def spec(self) -> InputSpec:
        """The input recipe the model was trained with."""
        return self.info.spec

    def logits(self, x: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        """Logits of N×3×S×S float32 inputs in [0, 1]."""
        batch = np.ascontiguousarray(x, dtype=np.float32)
        (out,) = self.session.run([OUTPUT_NAME], {INPUT_NAME: batch})
        return np.asarray(out, dtype=np.float32)

    def probabilities(self, x: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        """Softmax probabilities of N×3×S×S float32 inputs in [0, 1]."""
        return softmax(self.logits(x))


def softmax(logits: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Row-wise softmax, stable (max subtracted)."""
    shifted = logits - logits.max(axis=1, keepdims=True)
    e = np.exp(shifted)
    out: npt.NDArray[np.float32] = (e / e.sum(axis=1, keepdims=True)).astype(np.float32)
    return out


def predict_onnx(
    classifier: OnnxClassifier, inputs: npt.NDArray[np.uint8], batch_size: int = 256
) -> npt.NDArray[np.float32]:
    """Class probabilities of N×C×H×W uint8 inputs (as `runtime.predict` does with torch)."""
    outs = [
        classifier.probabilities(inputs[start : start + batch_size].astype(np.float32) / 255.0)
        for start in range(0, len(inputs), batch_size)
    ]
    if not outs:
        return np.zeros((0, len(CLASS_NAMES)), dtype=np.float32)
    return np.concatenate(outs)
