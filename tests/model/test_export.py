"""torch.export and ONNX exports compute what the model computes."""

from __future__ import annotations

import numpy as np
import torch

from cnmp_cli.model.cnmp import Batch
from tests.conftest import run_cli


def test_an_exported_program_computes_what_the_model_computes_at_other_sizes(trained_run, tmp_path):
    import json

    from cnmp_cli.model.export import example_inputs, export_program
    from cnmp_cli.predict import Predictor

    predictor = Predictor.load(trained_run.run_dir)
    out = export_program(predictor.model, predictor.spec, tmp_path / "model.pt2")
    loaded = torch.export.load(str(out)).module()
    model = predictor.model
    inputs = example_inputs(model, batch=2, n=4, m=30)
    with torch.no_grad():
        mu, sigma = model(Batch(*inputs))
        ts_mu, ts_sigma = loaded(*inputs)
    assert torch.allclose(mu, ts_mu, atol=1e-5) and torch.allclose(sigma, ts_sigma, atol=1e-5)
    meta = json.loads(out.with_suffix(".json").read_text())
    assert [c["name"] for c in meta["sm_channels"]] == ["x", "y"] and len(meta["sm_std"]) == 2
    assert meta["outputs"] == ["mu", "sigma"]  # one expert: the thesis's two outputs alone


def test_an_onnx_export_runs_in_onnxruntime_with_the_models_outputs(trained_run, tmp_path):
    import onnxruntime

    from cnmp_cli.model.export import example_inputs, export_program, input_names
    from cnmp_cli.predict import Predictor

    predictor = Predictor.load(trained_run.run_dir)
    out = export_program(predictor.model, predictor.spec, tmp_path / "model.onnx")
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    model = predictor.model
    inputs = example_inputs(model, batch=3, n=4, m=40)  # other sizes than at export
    feed = {name: x.numpy() for name, x in zip(input_names(model), inputs, strict=True) if x is not None}
    mu, sigma = session.run(["mu", "sigma"], feed)
    with torch.no_grad():
        want_mu, want_sigma = model(Batch(*inputs))
    np.testing.assert_allclose(mu, want_mu.numpy(), atol=1e-5)
    np.testing.assert_allclose(sigma, want_sigma.numpy(), atol=1e-5)


def test_an_export_to_an_unknown_format_is_one_clear_error(trained_run, tmp_path):
    proc = run_cli("export", str(trained_run.run_dir), "--out", str(tmp_path / "model.tflite"))
    assert proc.returncode == 2 and "expected a .pt2 (torch.export) or .onnx file" in proc.stderr
