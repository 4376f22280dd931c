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


def test_the_shifted_prior_is_part_of_both_exports_at_other_sizes(tmp_path):
    import onnxruntime

    from cnmp_cli.data.format import Channel
    from cnmp_cli.model.cnmp import CNMP, CNMPConfig
    from cnmp_cli.model.export import example_inputs, export_program, input_names
    from cnmp_cli.model.normalizer import Normalizer
    from cnmp_cli.model.spec import ModelSpec

    torch.manual_seed(0)
    model = CNMP(CNMPConfig(sm_dim=2, prior="shifted", hidden=16, latent=16)).eval()
    ones, none = np.ones(2, np.float32), np.zeros(0, np.float32)
    spec = ModelSpec(
        model.config, [Channel("pos", 2, "motor")], [], None, Normalizer(0 * ones, ones, none, none)
    )
    inputs = example_inputs(model, batch=3, n=4, m=40)
    inputs[2][0, 1] = 0.0  # a dim left unobserved
    plain = CNMP(model.config.model_copy(update={"prior": "none"})).eval()
    plain.load_state_dict(model.state_dict())  # the same weights without the prior
    with torch.no_grad():
        want_mu, _ = model(Batch(*inputs))
        plain_mu, _ = plain(Batch(*inputs))
    program = torch.export.load(str(export_program(model, spec, tmp_path / "m.pt2"))).module()
    np.testing.assert_allclose(program(*inputs)[0].detach().numpy(), want_mu.numpy(), atol=1e-5)
    session = onnxruntime.InferenceSession(str(export_program(model, spec, tmp_path / "m.onnx")))
    feed = {name: x.numpy() for name, x in zip(input_names(model), inputs, strict=True) if x is not None}
    np.testing.assert_allclose(session.run(["mu"], feed)[0], want_mu.numpy(), atol=1e-5)
    assert not torch.allclose(want_mu, plain_mu, atol=1e-3)  # the shift is in what was exported
