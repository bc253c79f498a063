"""ONNX export: the file carries its preprocessing; onnxruntime decodes as torch does."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from walkit_data.cli import app
from walkit_data.contracts import CLASS_NAMES
from walkit_data.decoder.data import load_inputs, read_frames, untrimmed_trials, window_index
from walkit_data.decoder.errors import DecoderError
from walkit_data.decoder.runtime import model_from_checkpoint

_MISSING = [m for m in ("onnx", "onnxruntime") if importlib.util.find_spec(m) is None]
needs_onnx = pytest.mark.skipif(
    bool(_MISSING),
    reason=f"{' and '.join(_MISSING)} not installed (pip install 'walkit-data[onnx]')",
)


@pytest.fixture(scope="module")
def exported(trained, tmp_path_factory):
    if _MISSING:
        pytest.skip(f"{' and '.join(_MISSING)} not installed (pip install 'walkit-data[onnx]')")
    from walkit_data.decoder.export import export_onnx

    target = tmp_path_factory.mktemp("onnx") / "decoder.onnx"
    result = export_onnx(trained / "checkpoints" / "best.pt", target)
    return target, result


@needs_onnx
def test_the_metadata_documents_the_input(trained, exported):
    import onnx

    target, result = exported
    _, spec, _ = model_from_checkpoint(trained / "checkpoints" / "best.pt")
    meta = {p.key: p.value for p in onnx.load(str(target)).metadata_props}
    assert json.loads(meta["walkit.input_spec"]) == spec.as_dict()
    assert json.loads(meta["walkit.class_names"]) == list(CLASS_NAMES)
    assert meta["walkit.window_length"] == str(spec.window)
    assert "255" in meta["walkit.normalisation"] and "RGB" in meta["walkit.normalisation"]
    assert json.loads(meta["walkit.input_shape"]) == ["N", 3, spec.size, spec.size]
    assert result["check_max_abs_diff"] is not None and result["check_max_abs_diff"] <= 1e-4


@needs_onnx
def test_onnxruntime_equals_torch_on_the_test_windows(tiny_dataset, trained, exported):
    from walkit_data.decoder.export import OnnxClassifier, predict_onnx
    from walkit_data.decoder.runtime import predict

    model, spec, _ = model_from_checkpoint(trained / "checkpoints" / "best.pt")
    test = window_index(read_frames(tiny_dataset.root), spec.window).split("test")
    inputs = load_inputs(tiny_dataset.root, test, spec, show_progress=False)
    assert len(inputs) > 20
    classifier = OnnxClassifier(exported[0], threads=1)
    assert classifier.spec == spec
    x = inputs.astype(np.float32) / 255.0
    with torch.no_grad():
        expected = model(torch.from_numpy(x)).numpy()
    got = classifier.logits(x)
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-4)
    np.testing.assert_allclose(predict_onnx(classifier, inputs), predict(model, inputs), atol=1e-4)


@needs_onnx
def test_the_online_decoder_runs_the_export_like_torch(tiny_dataset, trained, exported):
    from walkit_data.decoder.export import OnnxClassifier
    from walkit_data.decoder.online import OnlineDecoder, decode_trial

    model, spec, _ = model_from_checkpoint(trained / "checkpoints" / "best.pt")
    trial = untrimmed_trials(tiny_dataset.root)[0]
    by_torch = decode_trial(OnlineDecoder(model, spec), tiny_dataset.root, trial)
    classifier = OnnxClassifier(exported[0], threads=1)
    by_onnx = decode_trial(OnlineDecoder(classifier, classifier.spec), tiny_dataset.root, trial)
    assert len(by_onnx["t_s"]) == len(by_torch["t_s"]) > 5
    np.testing.assert_allclose(by_onnx["probabilities"], by_torch["probabilities"], atol=1e-4)
    np.testing.assert_array_equal(by_onnx["post"], by_torch["post"])


@needs_onnx
def test_cli_export_then_online_and_bench_with_onnx(tiny_dataset, trained, tmp_path):
    import shutil

    out = tmp_path / "results"
    shutil.copytree(trained / "checkpoints", out / "checkpoints")
    runner = CliRunner()
    res = runner.invoke(app, ["decoder", "export", "--format", "onnx", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / "decoder.onnx").is_file() and "onnxruntime matches torch" in res.output
    onnx_file = str(out / "decoder.onnx")
    res = runner.invoke(
        app,
        ["decoder", "online", str(tiny_dataset.root), "--out", str(out), "--onnx", onnx_file],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["online"]["runtime"]["engine"] == "onnxruntime"
    assert doc["online"]["trials_ok"] >= 1
    res = runner.invoke(
        app,
        [
            "decoder",
            "bench",
            "--out",
            str(out),
            "--onnx",
            onnx_file,
            "--iterations",
            "10",
            "--resnet-iterations",
            "1",
            "--frame-side",
            "96",
            "--threads",
            "1",
        ],
    )
    assert res.exit_code == 0, res.output
    latency = json.loads((out / "metrics.json").read_text())["latency"]
    assert latency["onnx_path"]["n"] == 10 and latency["path"]["n"] == 10


@needs_onnx
def test_a_file_that_is_not_a_walkit_export_is_refused(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    from walkit_data.decoder.export import OnnxClassifier

    node = helper.make_node("Identity", ["input"], ["logits"])
    graph = helper.make_graph(
        [node],
        "plain",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 4])],
        [helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, 4])],
    )
    path = tmp_path / "plain.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    with pytest.raises(DecoderError, match="not a walkit decoder export"):
        OnnxClassifier(path)
    with pytest.raises(DecoderError, match="decoder export"):
        OnnxClassifier(tmp_path / "missing.onnx")


@needs_onnx
def test_export_without_a_checkpoint_writes_nothing(tmp_path):
    from walkit_data.decoder.export import export_onnx

    with pytest.raises(DecoderError, match="decoder train"):
        export_onnx(tmp_path / "checkpoints" / "best.pt", tmp_path / "decoder.onnx")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(importlib.util.find_spec("onnx") is not None, reason="onnx is installed")
def test_export_without_onnx_names_the_extra(trained, tmp_path):
    from walkit_data.decoder.export import export_onnx
    from walkit_data.extras import MissingExtraError

    with pytest.raises(MissingExtraError, match=r"walkit-data\[onnx\]"):
        export_onnx(trained / "checkpoints" / "best.pt", tmp_path / "decoder.onnx")
    assert not (tmp_path / "decoder.onnx").exists()
