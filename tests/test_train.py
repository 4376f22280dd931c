"""Training: it learns, it is reproducible, it resumes exactly, and its config is validated."""

from __future__ import annotations

import csv
import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from safetensors.torch import load_file

from cnmp_cli import CNMP, CnmpError, compose_config, load_demos, record, train
from cnmp_cli.batching import DemoTensors
from cnmp_cli.config import hydra_string
from cnmp_cli.model.spec import build_spec
from cnmp_cli.train import TrainingInterrupted, validation_mae

from .conftest import SMALL_TRAINING, run_cli


def small(obstacle_file, run_dir, *extra):
    overrides = [f"task.dataset={obstacle_file}", f"run_dir={run_dir}", *SMALL_TRAINING, *extra]
    cfg, raw = compose_config(overrides)
    return cfg, raw, overrides


def test_seeded_training_brings_validation_error_well_below_the_untrained_model(trained_run, obstacle_file):
    cfg, _, _ = small(obstacle_file, "unused")
    demos = load_demos(obstacle_file)
    spec = build_spec(demos, cfg.model.model_dump(), cfg.task.name)
    torch.manual_seed(cfg.trainer.seed)
    untrained = validation_mae(CNMP(spec.config), DemoTensors(demos.split("valid"), spec), spec)
    assert trained_run.best_val_mae < 0.2 * untrained
    assert trained_run.best_val_mae < 0.02  # y spans about 0.9


def test_validation_conditions_each_demo_at_the_phases_given_as_runs_are(trained_run, obstacle_file):
    """trainer.val_condition_at: each validation demo conditioned on its own points at those phases (the
    default: its start); its end besides its start lowers the error, and its end alone gives an error of
    the start's order."""
    from cnmp_cli.predict import Predictor

    predictor = Predictor.load(trained_run.run_dir)
    demos = load_demos(obstacle_file)
    valid = DemoTensors(demos.split("valid"), predictor.spec)
    start = validation_mae(predictor.model, valid, predictor.spec)
    assert start == validation_mae(predictor.model, valid, predictor.spec, [0.0])
    ends = validation_mae(predictor.model, valid, predictor.spec, [0.0, 1.0])
    assert ends < start
    assert validation_mae(predictor.model, valid, predictor.spec, [1.0]) < 2 * start
    with pytest.raises(CnmpError, match="val_condition_at"):
        compose_config(["trainer.val_condition_at=[0,1.5]"])


def test_run_folder_holds_config_overrides_metrics_and_both_checkpoints(trained_run):
    run = trained_run.run_dir
    for name in (
        "config.yaml",
        "overrides.yaml",
        "metrics.csv",
        "model.safetensors",
        "model.json",
        "last.safetensors",
        "last.json",
    ):
        assert (run / name).is_file(), name
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert [int(r["step"]) for r in rows] == list(range(250, trained_run.steps + 1, 250))
    assert min(float(r["val_mae"]) for r in rows) == pytest.approx(trained_run.best_val_mae, rel=1e-5)


def test_same_seed_gives_the_same_model_on_cpu(obstacle_file, tmp_path):
    a = train(*small(obstacle_file, tmp_path / "a", "trainer.steps=300"))
    b = train(*small(obstacle_file, tmp_path / "b", "trainer.steps=300"))
    wa, wb = load_file(a.run_dir / "last.safetensors"), load_file(b.run_dir / "last.safetensors")
    assert wa.keys() == wb.keys()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    c = train(*small(obstacle_file, tmp_path / "c", "trainer.steps=300", "trainer.seed=1"))
    wc = load_file(c.run_dir / "last.safetensors")
    assert not torch.equal(wa["model.encoder.0.weight"], wc["model.encoder.0.weight"])


def test_interrupted_training_saves_its_step_and_resumes_exactly_where_it_stopped(obstacle_file, tmp_path):
    full = train(*small(obstacle_file, tmp_path / "full", "trainer.steps=750"))

    def ctrl_c_at_step_500(step, steps, loss, val):
        if step == 500:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingInterrupted) as stopped:
        train(*small(obstacle_file, tmp_path / "half", "trainer.steps=750"), on_progress=ctrl_c_at_step_500)
    half_dir = stopped.value.run_dir
    assert stopped.value.step == 500
    assert f"trainer.resume={half_dir}" in str(stopped.value)
    assert json.loads((half_dir / "last.json").read_text())["info"]["step"] == 500

    resumed = train(*small(obstacle_file, tmp_path / "unused", f"trainer.resume={half_dir}"))
    assert resumed.run_dir == half_dir
    wf, wr = load_file(full.run_dir / "last.safetensors"), load_file(half_dir / "last.safetensors")
    assert all(torch.equal(wf[k], wr[k]) for k in wf)

    def rows(run):
        return [(r["step"], r["val_mae"]) for r in csv.DictReader((run / "metrics.csv").open())]

    assert rows(full.run_dir) == rows(half_dir)


def test_a_run_stopped_between_validations_by_sigint_then_sigterm_resumes_to_the_same_weights_and_metrics(
    obstacle_file, tmp_path
):
    """Stops at steps 300 and 650, each inside a validation window (every 250 steps): the resumed run logs
    each window's mean loss over all of its steps, as the uninterrupted run does."""
    full = train(*small(obstacle_file, tmp_path / "full", "trainer.steps=750"))

    def stop_at(at: int, signum: int):
        def on_progress(step, steps, loss, val):
            if step == at:
                os.kill(os.getpid(), signum)

        return on_progress

    with pytest.raises(TrainingInterrupted) as stopped:
        cut = small(obstacle_file, tmp_path / "cut", "trainer.steps=750")
        train(*cut, on_progress=stop_at(300, signal.SIGINT))
    run = stopped.value.run_dir
    resume = small(obstacle_file, tmp_path / "unused", f"trainer.resume={run}")
    with pytest.raises(TrainingInterrupted) as stopped:
        train(*resume, on_progress=stop_at(650, signal.SIGTERM))
    assert (stopped.value.step, stopped.value.exit_code) == (650, 143)
    train(*resume)

    def rows(run):
        return [(r["step"], r["loss"], r["val_mae"]) for r in csv.DictReader((run / "metrics.csv").open())]

    assert rows(full.run_dir) == rows(run) and len(rows(run)) == 3
    wf, wr = load_file(full.run_dir / "last.safetensors"), load_file(run / "last.safetensors")
    assert all(torch.equal(wf[k], wr[k]) for k in wf)


def test_a_resume_given_data_keeps_its_own_file_and_refuses_another(obstacle_file, tmp_path):
    """``data=FILE`` beside ``trainer.resume=`` must be the run's own file, however it is written: the same
    file resumes, another is one line (not OmegaConf's "Key 'data' is not in struct")."""
    import shutil

    first = train(*small(obstacle_file, tmp_path / "runs", "trainer.steps=40", "trainer.val_every=20"))
    again = [f"trainer.resume={first.run_dir}", f"data={obstacle_file}", "trainer.steps=60"]
    assert train(*compose_config(again), again).run_dir == first.run_dir
    other = tmp_path / "other.h5"
    shutil.copy(obstacle_file, other)
    moved = [f"trainer.resume={first.run_dir}", f"data={other}", "trainer.steps=80"]
    with pytest.raises(CnmpError, match=r"data=.*other.h5 is not the run's file .*obstacle"):
        train(*compose_config(moved), moved)
    relative = [
        f"trainer.resume={first.run_dir}",
        f"data={os.path.relpath(obstacle_file)}",
        "trainer.steps=70",
    ]
    assert train(*compose_config(relative), relative).run_dir == first.run_dir  # the same file, written apart


def test_resume_of_a_folder_that_is_no_run_is_refused(obstacle_file, tmp_path):
    with pytest.raises(CnmpError, match="expected a run folder"):
        train(*small(obstacle_file, tmp_path, f"trainer.resume={tmp_path}"))


@pytest.mark.parametrize(
    "override, message",
    [
        (["model.hiden=3"], "unknown key 'model.hiden', expected one of model.hidden"),
        (["task=nosuch"], "task=nosuch does not exist, expected one of file, modes, obstacle2d"),
        (["task=sub/x"], "task=sub/x does not exist, expected one of file, modes, obstacle2d"),
        (["date=x.h5"], "unknown key 'date', expected one of task, model, trainer, run_dir, data"),
        (["trainer.lr=-1"], "trainer.lr=-1: Input should be greater than 0"),
        (["trainer.device=tpu"], "trainer.device='tpu'"),
        (["task=nosuchtask"], "nosuchtask"),
        (["+trainer.extra=1"], "unknown key 'trainer.extra', expected one of trainer.steps"),
        (["model.image_head=kp"], "model.image_head='kp': Input should be 'flatten' or 'keypoints'"),
    ],
)
def test_a_bad_config_key_or_value_is_named_with_what_is_allowed(override, message):
    with pytest.raises(CnmpError) as err:
        compose_config(override)
    assert message in str(err.value)


def test_ur10_visual_takes_the_keypoint_image_head_and_the_default_stays_flatten():
    """docs/sweeps/visual-keypoints.md: the task config sets it; rooms (§7.2, images too) keeps §7.2's."""
    assert compose_config(["task=ur10-visual"])[0].model.image_head == "keypoints"
    assert compose_config(["task=rooms"])[0].model.image_head == "flatten"


def test_data_file_trains_with_the_packaged_defaults_not_the_default_tasks_overrides(obstacle_file):
    """``data=FILE`` (a user's own file) takes none of conf/task/obstacle2d.yaml's tuning, which is the
    task group's default; ``task=NAME`` beside it keeps that task's."""
    from cnmp_cli.config import TrainerConfig
    from cnmp_cli.model.cnmp import ModelConfig

    own, _ = compose_config([f"data={obstacle_file}"])
    assert own.task.name == "obstacle2d" and own.task.dataset == str(obstacle_file)  # as the file records
    assert own.trainer.bend_noise == TrainerConfig().bend_noise and not own.trainer.bend_nearest
    assert own.model.time_init == ModelConfig().time_init and own.model.value_init == ModelConfig().value_init
    # the two defaults chosen on the development suite (conf/task/file.yaml, docs/bench/sweep)
    assert own.model.prior == "shifted" and own.trainer.patience == 10
    tuned, _ = compose_config(["task=obstacle2d", f"data={obstacle_file}"])
    assert tuned.trainer.bend_nearest and tuned.model.value_init != ModelConfig().value_init
    assert tuned.model.prior == ModelConfig().prior == "none" and tuned.trainer.patience is None


def test_a_task_dataset_without_task_takes_the_config_of_the_task_the_file_records(obstacle_file, tmp_path):
    """``task.dataset=FILE`` alone: the recorded task's config where there is one, else ``data=FILE``'s
    packaged defaults, never the default task's (obstacle2d's) tuning for another task's file."""
    import h5py

    from cnmp_cli.config import CONF_DIR
    from cnmp_cli.model.cnmp import ModelConfig

    def recording_task(name: str | None) -> Path:
        path = tmp_path / f"{name or 'unnamed'}.h5"
        with h5py.File(path, "w") as f:
            group = f.create_group("data")
            if name:
                group.attrs["task"] = json.dumps({"name": name})
        return path

    pick = compose_config([f"task.dataset={recording_task('ur10-pick-place')}"])[0]
    assert pick.task.name == "ur10-pick-place" and pick.trainer.steps == 30000  # conf/task/ur10-pick-place
    assert pick.model.value_init == ModelConfig().value_init
    for name in ("my-arm", None):
        own = compose_config([f"task.dataset={recording_task(name)}"])[0]
        assert own.task.name == (name or "unnamed") and own.model.value_init == ModelConfig().value_init
        assert not own.trainer.bend_nearest and own.model.time_init == ModelConfig().time_init
    assert compose_config([f"task.dataset={recording_task('x')}", "task.name=y"])[0].task.name == "y"
    assert compose_config([f"task.dataset={obstacle_file}"])[0].trainer.bend_nearest  # obstacle2d's own
    with pytest.raises(CnmpError, match=r"task.dataset=.*not.h5: not a readable HDF5 file"):
        (tmp_path / "not.h5").write_text("a,b\n1,2\n")
        compose_config([f"task.dataset={tmp_path / 'not.h5'}"])
    # a user's task option whose task.name is the recorded one, whatever the option is called
    gain, user = recording_task("gain"), tmp_path / "conf"
    (user / "task").mkdir(parents=True)
    for option, n_max in (("mine", 3), ("theirs", 4)):
        mine = {"task": {"name": "gain", "dataset": "x.h5"}, "trainer": {"n_max": n_max}}
        (user / "task" / f"{option}.yaml").write_text("# @package _global_\n" + yaml.safe_dump(mine))
        if option == "mine":
            assert compose_config([f"task.dataset={gain}"], user)[0].trainer.n_max == 3
    with pytest.raises(
        CnmpError, match=r"records task 'gain', which the task options mine, theirs all train"
    ):
        compose_config([f"task.dataset={gain}"], user)
    named = {"task": {"name": "gain", "dataset": "x.h5"}, "trainer": {"n_max": 2}}
    (user / "task" / "gain.yaml").write_text("# @package _global_\n" + yaml.safe_dump(named))
    assert compose_config([f"task.dataset={gain}"], user)[0].trainer.n_max == 2  # the one named after it
    packaged = (CONF_DIR / "config.yaml").read_text()
    assert "  - task: obstacle2d" in packaged
    (user / "config.yaml").write_text(packaged.replace("  - task: obstacle2d", "  - task: theirs"))
    assert compose_config([f"task.dataset={gain}"], user)[0].trainer.n_max == 4  # their default, first
    assert compose_config([f"task.dataset={obstacle_file}"], user)[0].trainer.bend_nearest  # obstacle2d's


def test_dataset_of_another_task_is_refused(obstacle_file, tmp_path):
    cfg, raw, overrides = small(obstacle_file, tmp_path, "task.name=rooms")
    with pytest.raises(CnmpError, match="recorded for task 'obstacle2d', but task.name is 'rooms'"):
        train(cfg, raw, overrides)


def test_two_process_ddp_training_matches_the_single_process_run(obstacle_file, tmp_path):
    """Same global batch and seed: DistributedDataParallel over 2 CPU processes (gloo) computes the same
    steps as one process, up to floating-point summation order."""
    import csv

    common = [f"task.dataset={obstacle_file}", "trainer.steps=60", "trainer.val_every=20"]
    proc = run_cli("train", "--nproc", "2", *common, f"run_dir={tmp_path / 'ddp'}")
    assert proc.returncode == 0, proc.stderr
    single = run_cli("train", *common, f"run_dir={tmp_path / 'single'}")
    assert single.returncode == 0, single.stderr
    runs = {k: list((tmp_path / k / "obstacle2d").iterdir()) for k in ("ddp", "single")}
    assert len(runs["ddp"]) == 1  # only rank 0 writes a run folder

    def rows(run):
        with (run / "metrics.csv").open() as fh:
            return [(float(r["loss"]), float(r["val_mae"])) for r in csv.DictReader(fh)]

    ddp, one = rows(runs["ddp"][0]), rows(runs["single"][0])
    assert len(ddp) == len(one) == 3
    for (loss_d, val_d), (loss_s, val_s) in zip(ddp, one, strict=True):
        assert abs(val_d - val_s) <= 1e-3 * val_s and abs(loss_d - loss_s) <= 1e-3 * abs(loss_s) + 1e-4


def test_a_hydra_multirun_sweep_trains_each_point_in_parallel_with_joblib(obstacle_file, tmp_path):
    import csv

    proc = run_cli(
        "train",
        "-m",
        f"data={obstacle_file}",  # a sweep on a file of one's own: data= as in a single run
        "trainer.steps=40",
        "trainer.val_every=20",
        "model.hidden=16,32",
        f"run_dir={tmp_path}",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
    )
    assert proc.returncode == 0, proc.stderr
    (table,) = (tmp_path / "sweeps").glob("*/sweep.csv")
    with table.open() as fh:
        rows = list(csv.DictReader(fh))
    swept = [[o for o in r["overrides"].split() if o.startswith("model.hidden")] for r in rows]
    assert sorted(swept) == [["model.hidden=16"], ["model.hidden=32"]]
    assert all(r["overrides"].startswith(f"data={obstacle_file} ") for r in rows)  # as given
    settings = [line for line in table.with_suffix(".md").read_text().splitlines() if "model.hidden=" in line]
    assert len(settings) == 2 and all(f"{float(r['best_val_mae']):.4g}" in "".join(settings) for r in rows)
    hidden = sorted(
        json.loads((Path(r["run_dir"]) / "model.json").read_text())["model"]["hidden"] for r in rows
    )
    assert hidden == [16, 32]
    for r in rows:  # data=: the packaged defaults, none of conf/task/obstacle2d.yaml's tuning
        saved = yaml.safe_load((Path(r["run_dir"]) / "config.yaml").read_text())
        assert saved["task"]["name"] == "obstacle2d" and saved["trainer"]["bend_noise"] == 0.0


def test_a_sweep_over_files_trains_each_as_cnmp_train_would_with_its_own_task_and_a_users_task(
    obstacle_file, tmp_path
):
    """Each job composes its overrides as ``cnmp train`` does: a sweep over two files of different tasks
    (one with a name Hydra must read quoted) takes each file's task config, and a user's ``conf/`` reaches
    the sweep's jobs, as ``./conf`` or ``--config-dir``: its ``task/`` option and its ``config.yaml``
    (whose ``run_dir`` the sweep's own folder follows too, though it has no ``hydra:`` settings)."""
    from cnmp_cli import record
    from cnmp_cli.config import CONF_DIR

    odd = record("tanh-blend", tmp_path / "tanh,blend [1].h5", n_demos=4, n_valid=1, steps=30).path
    conf = tmp_path / "conf"
    (conf / "task").mkdir(parents=True)
    mine = {"task": {"name": "tanh-blend", "dataset": str(odd)}, "trainer": {"n_max": 3}}
    (conf / "task" / "mine.yaml").write_text("# @package _global_\n" + yaml.safe_dump(mine))
    defaults = yaml.safe_load((CONF_DIR / "config.yaml").read_text())["defaults"]  # no hydra: settings
    (conf / "config.yaml").write_text(
        yaml.safe_dump({"defaults": defaults, "run_dir": str(tmp_path / "mine")})
    )
    short = ["trainer.steps=20", "trainer.val_every=10"]
    files = run_cli("train", "-m", f"task.dataset={obstacle_file},'{odd}'", *short, cwd=tmp_path)  # ./conf
    assert files.returncode == 0, files.stderr
    (tmp_path / "elsewhere").mkdir()
    given = ["--config-dir", str(conf), "-m", "task=mine", "model.hidden=16,32", *short]
    users = run_cli("train", *given, cwd=tmp_path / "elsewhere")
    assert users.returncode == 0, users.stderr
    assert not (tmp_path / "runs").exists() and not (tmp_path / "multirun").exists()  # their run_dir only
    assert (
        not (tmp_path / "elsewhere" / "runs").exists() and not (tmp_path / "elsewhere" / "multirun").exists()
    )
    saved = {}  # a job's overrides: its run's config
    for table in (tmp_path / "mine" / "sweeps").glob("*/sweep.csv"):
        with table.open() as fh:
            for r in csv.DictReader(fh):
                saved[r["overrides"]] = yaml.safe_load((tmp_path / r["run_dir"] / "config.yaml").read_text())
    assert len(saved) == 4, sorted(saved)
    for dataset in (obstacle_file, odd):
        written = f"task.dataset={hydra_string(str(dataset))}"
        _, single = compose_config([written, *short], conf)
        for section in ("task", "model", "trainer", "run_dir"):
            assert saved[" ".join([written, *short])][section] == single[section], (dataset, section)
    assert single["trainer"]["n_max"] == 2  # the tanh-blend file: conf/task/tanh-blend.yaml
    for typed in (f"data={odd}", f"task.dataset={odd}"):  # a single run takes the odd name unquoted too
        assert compose_config([typed], conf)[1]["task"] == single["task"], typed
    for hidden in (16, 32):
        theirs = saved[" ".join(["task=mine", f"model.hidden={hidden}", *short])]
        assert theirs["trainer"]["n_max"] == 3 and theirs["task"]["dataset"] == str(odd)
        assert theirs["model"]["hidden"] == hidden


def test_a_bad_key_or_a_missing_file_in_a_sweep_is_one_error_before_any_job_starts(obstacle_file, tmp_path):
    proc = run_cli("train", "-m", "model.hidden=16,32", "trainer.stepz=3", f"run_dir={tmp_path}")
    assert proc.returncode == 2 and "unknown key 'trainer.stepz'" in proc.stderr
    missing = tmp_path / "none.h5"  # the second of two files: each job's file is looked for first
    files = run_cli("train", "-m", f"task.dataset={obstacle_file},{missing}", f"run_dir={tmp_path}")
    assert files.returncode == 2 and f"{missing}: no such file" in files.stderr
    typo = run_cli("train", "-m", "model.hidden=16,32", "hydra/launcher=jobib", f"run_dir={tmp_path}")
    assert typo.returncode == 2 and len(typo.stderr.strip().splitlines()) == 1, typo.stderr
    assert (
        "hydra/launcher=jobib does not exist, expected one of basic" in typo.stderr
        and "joblib" in typo.stderr
    )
    alone = run_cli("train", "-m", "model.hidden=16,32", "hydra.launcher.n_jobs=2", f"run_dir={tmp_path}")
    assert alone.returncode == 2 and "'hydra.launcher.n_jobs' in Hydra's settings" in alone.stderr
    assert "Traceback" not in proc.stderr + files.stderr and not (tmp_path / "sweeps").exists()


def test_a_bad_ddp_request_is_one_error_before_any_process_starts(tmp_path):
    odd = run_cli("train", "--nproc", "3", f"run_dir={tmp_path}")
    assert odd.returncode == 2 and "not divisible by --nproc 3" in odd.stderr
    missing = run_cli("train", "--nproc", "2", f"task.dataset={tmp_path / 'none.h5'}", f"run_dir={tmp_path}")
    assert missing.returncode == 2 and "none.h5: no such file" in missing.stderr
    assert "Traceback" not in missing.stderr + odd.stderr and not (tmp_path / "obstacle2d").exists()


def test_a_static_scene_image_is_held_once_per_demo_and_a_changing_one_per_step(tmp_path):
    from cnmp_cli import record

    path = record("rooms", tmp_path / "rooms.h5", n_demos=3, n_valid=0, steps=20).path
    demos = load_demos(path)
    cfg, _ = compose_config(["task=rooms", f"task.dataset={path}"])
    spec = build_spec(demos, cfg.model.model_dump(), cfg.task.name)
    static = DemoTensors(demos.demos, spec)
    assert static.images.shape == (3, 1, 32, 32)
    demo, step = torch.tensor([2, 0]), torch.tensor([7, 19])
    for k in range(2):
        want = demos.demos[int(demo[k])].obs["image"][int(step[k])]
        assert torch.equal(static.image_at(demo, step)[k], torch.from_numpy(want))
    demos.demos[1].obs["image"][5:] = 0  # the scene changes in demo 1: frames are kept per step
    moving = DemoTensors(demos.demos, spec)
    assert moving.images.shape == (3, 20, 32, 32)
    assert int(moving.image_at(torch.tensor([1]), torch.tensor([6]))[0].sum()) == 0


def _seeded_batch(obstacle_file, n_min=1, **noise):
    """One training batch of 64 samples from seed 3 of ``obstacle_file``'s training demos, with ``noise``."""
    cfg, _, _ = small(obstacle_file, "unused")
    demos = load_demos(obstacle_file)
    data = DemoTensors(demos.split("train"), build_spec(demos, cfg.model.model_dump(), cfg.task.name))
    return data.sample(torch.Generator().manual_seed(3), 64, 5, 16, 0.3, n_min, **noise)


def test_observation_noise_moves_the_observations_only_and_none_keeps_the_random_stream(obstacle_file):
    exact, again, noisy = (_seeded_batch(obstacle_file, obs_noise=n) for n in (0.0, 0.0, 0.1))
    assert torch.equal(exact.obs_y, again.obs_y)
    for name in ("obs_t", "obs_dim_mask", "obs_mask", "query_t", "target_y"):  # the same samples
        assert torch.equal(getattr(exact, name), getattr(noisy, name)), name
    moved = (noisy.obs_y - exact.obs_y).flatten()
    assert 0.08 < float(moved.std()) < 0.12 and abs(float(moved.mean())) < 0.02
    with pytest.raises(CnmpError, match="obs_noise"):
        compose_config(["trainer.obs_noise=-0.1"])


@pytest.mark.parametrize("width", [None, 0.04])
def test_bend_noise_bends_observations_and_targets_by_one_bump_at_the_first_observation(obstacle_file, width):
    from cnmp_cli.batching import BEND_WIDTH

    exact = _seeded_batch(obstacle_file)
    bent = _seeded_batch(obstacle_file, bend_noise=0.1, **({"bend_width": width} if width else {}))
    width = width or BEND_WIDTH
    for name in ("obs_t", "obs_dim_mask", "obs_mask", "query_t"):  # the same samples
        assert torch.equal(getattr(exact, name), getattr(bent, name)), name
    centre = exact.obs_t[:, :1]  # (B, 1, 1)
    heights = []
    for t, moved in (
        (exact.obs_t, bent.obs_y - exact.obs_y),
        (exact.query_t, bent.target_y - exact.target_y),
    ):
        bump = torch.exp(-0.5 * ((t - centre) / width) ** 2)  # (B, N, 1)
        near = bump[..., 0] > 0.5
        heights.append(torch.where(near[..., None], moved / bump, torch.nan))
        assert torch.all(moved[bump[..., 0] < 1e-3].abs() < 1e-3)  # back on the demo away from the bump
    height = bent.obs_y[:, 0] - exact.obs_y[:, 0]  # (B, D): the bump's height, at its centre
    for h in heights:  # observations and targets are moved by the same bump
        same = ~torch.isnan(h[..., 0])
        assert torch.allclose(h[same], height[:, None].expand_as(h)[same], atol=1e-4)
    shown = exact.obs_dim_mask[:, 0].bool()  # (B, D): the dims the first observation shows
    assert (~shown).any() and torch.all(height[~shown] == 0)  # a hidden dim is not bent
    assert 0.07 < float(height[shown].std()) < 0.13 and abs(float(height[shown].mean())) < 0.03
    both = shown.all(dim=1)
    assert float((height[both, 0] - height[both, 1]).abs().median()) > 0.03  # one height per dim
    exact, bent = (_seeded_batch(obstacle_file, n_min=0, bend_noise=n) for n in (0.0, 0.1))
    empty = exact.obs_mask[:, 0] == 0  # samples without observations: their targets are not bent
    assert empty.any() and torch.equal(bent.target_y[empty], exact.target_y[empty])
    assert not torch.equal(bent.target_y[~empty], exact.target_y[~empty])
    with pytest.raises(CnmpError, match="bend_noise"):
        compose_config(["trainer.bend_noise=-0.1"])
    with pytest.raises(CnmpError, match="bend_width"):
        compose_config(["trainer.bend_width=0"])


def test_bend_nearest_bends_the_demo_nearest_to_the_bent_observation(obstacle_file):
    from cnmp_cli.batching import BEND_WIDTH

    own, nearest = (_seeded_batch(obstacle_file, bend_noise=0.3, bend_nearest=n) for n in (False, True))
    assert torch.equal(own.obs_t, nearest.obs_t)  # equal-length demos: the same phases
    shown = nearest.obs_dim_mask[:, 0].bool()  # (B, D): the dims the first observation shows
    assert torch.allclose(own.obs_y[:, 0][shown], nearest.obs_y[:, 0][shown], atol=1e-5)  # the same bend
    cfg, _, _ = small(obstacle_file, "unused")
    demos = load_demos(obstacle_file)
    data = DemoTensors(demos.split("train"), build_spec(demos, cfg.model.model_dump(), cfg.task.name))
    steps = data.sm.shape[1] - 1  # equal-length demos: sample index = phase * steps

    def index(phase: torch.Tensor) -> torch.Tensor:
        return torch.round(phase * steps).long()

    start = data.sm[:, index(nearest.obs_t[:, 0, 0])].transpose(0, 1)  # (B, J, D): each demo there
    gaps = (((start - nearest.obs_y[:, None, 0]) ** 2) * shown[:, None].float()).sum(-1)  # (B, J)
    two = gaps.topk(2, dim=1, largest=False).values
    unique = two[:, 1] - two[:, 0] > 1e-6  # one demo strictly nearest
    on_chosen = data.sm[gaps.argmin(dim=1)[:, None], index(nearest.query_t[..., 0])]  # (B, n_targets, D)
    far = torch.exp(-0.5 * ((nearest.query_t - nearest.obs_t[:, :1]) / BEND_WIDTH) ** 2)[..., 0] < 1e-3
    far_unique = far & unique[:, None]
    assert far_unique.any() and torch.allclose(nearest.target_y[far_unique], on_chosen[far_unique], atol=1e-3)
    # a tie (x only: every obstacle2d demo has x = t) keeps the sample's own demo, not the first one
    tied = ~unique
    assert tied.any() and torch.allclose(nearest.target_y[tied], own.target_y[tied], atol=1e-5)
    moved = (nearest.target_y - own.target_y).abs().amax(dim=(1, 2)) > 1e-3
    assert 0 < int(moved.sum()) < len(moved)  # some samples changed demo, not all
    noisy, noisy_nearest = (
        _seeded_batch(obstacle_file, obs_noise=0.1, bend_noise=0.3, bend_nearest=n) for n in (False, True)
    )
    seen = noisy.obs_dim_mask[:, 0].bool()  # with observation noise: the same noisy bent observation
    assert torch.allclose(noisy.obs_y[:, 0][seen], noisy_nearest.obs_y[:, 0][seen], atol=1e-5)
    kept = (noisy_nearest.target_y - noisy.target_y).abs().amax(dim=(1, 2)) < 1e-5
    assert kept.any() and torch.allclose(noisy_nearest.obs_y[kept], noisy.obs_y[kept], atol=1e-5)
    with pytest.raises(CnmpError, match="bend_nearest"):
        compose_config(["trainer.bend_nearest=maybe"])


def test_weight_decay_switches_the_optimizer_to_adamw_and_a_negative_one_is_refused():
    from cnmp_cli.train import make_optimizer

    net = torch.nn.Linear(2, 2)
    cfg, _ = compose_config(["trainer.weight_decay=0.01"])
    opt = make_optimizer(net, cfg.trainer)
    assert isinstance(opt, torch.optim.AdamW) and opt.defaults["weight_decay"] == 0.01
    plain, _ = compose_config([])
    assert type(make_optimizer(net, plain.trainer)) is torch.optim.Adam
    with pytest.raises(CnmpError, match="weight_decay"):
        compose_config(["trainer.weight_decay=-1"])


def test_the_fused_optimizer_takes_the_steps_of_the_per_tensor_one():
    from torch import nn

    from cnmp_cli.train import make_optimizer

    torch.manual_seed(0)
    nets = [nn.Sequential(nn.Linear(3, 16), nn.Tanh(), nn.Linear(16, 2)) for _ in "ab"]
    nets[1].load_state_dict(nets[0].state_dict())
    start = [w.detach().clone() for w in nets[0].parameters()]
    trainer = compose_config([])[0].trainer
    fused, plain = make_optimizer(nets[0], trainer), torch.optim.Adam(nets[1].parameters(), lr=trainer.lr)
    x = torch.randn(32, 3)
    for _ in range(50):
        for net, opt in zip(nets, (fused, plain), strict=True):
            opt.zero_grad()
            net(x).pow(2).sum().backward()
            opt.step()
    assert fused.defaults["fused"] and not plain.defaults["fused"]
    pairs = zip(nets[0].parameters(), nets[1].parameters(), start, strict=True)
    apart, moved = np.array([[(a - b).abs().max().item(), (a - w).abs().max().item()] for a, b, w in pairs]).T
    assert apart.max() < 1e-5 < 1e-3 < moved.min()  # 50 steps of 1e-3 move every layer; both alike


def test_test_demos_are_recorded_under_their_mask_and_never_trained_or_validated_on(tmp_path):
    from cnmp_cli.train import train_valid_demos

    path = record("obstacle2d", tmp_path / "o.h5", n_demos=6, n_valid=2, n_test=3).path
    demos = load_demos(path)
    masks = {k: set(v) for k, v in demos.masks.items()}
    assert [len(masks[k]) for k in ("train", "valid", "test")] == [6, 2, 3]
    assert not masks["train"] & masks["test"] and not masks["valid"] & masks["test"]
    assert masks["train"] | masks["valid"] | masks["test"] == {d.name for d in demos.demos}
    # the training and validation demos are those of a file recorded without test demos
    plain = load_demos(record("obstacle2d", tmp_path / "p.h5", n_demos=6, n_valid=2).path)
    for a, b in zip(plain.demos, demos.demos[:8], strict=False):
        assert np.array_equal(a.obs["y"], b.obs["y"])
    notes = []
    train_demos, valid = train_valid_demos(demos, 0, None, notes.append)
    used = {d.name for d in train_demos + valid}
    assert used == masks["train"] | masks["valid"] and not used & masks["test"]
    assert any("3 test demos" in n for n in notes)
    # without a valid mask, the held-out tenth is drawn from the training demos, never the test ones
    del demos.masks["valid"]
    train_demos, valid = train_valid_demos(demos, 0, None, notes.append)
    assert not {d.name for d in train_demos + valid} & masks["test"]
    # a file of test demos only is refused for training
    only = load_demos(record("obstacle2d", tmp_path / "t.h5", n_demos=0, n_valid=0, n_test=2).path)
    assert len(only.masks["test"]) == 2 and not only.masks.get("train") and not only.masks.get("valid")
    with pytest.raises(CnmpError, match="holds no training demos"):
        train_valid_demos(only, 0, None, notes.append)


def test_a_negative_or_lone_test_count_is_one_clear_error(tmp_path):
    with pytest.raises(CnmpError, match="--n-test -1: expected a number of test demos >= 0"):
        record("obstacle2d", tmp_path / "o.h5", n_demos=4, n_test=-1)
    with pytest.raises(CnmpError, match="--n-demos 0: expected at least 1"):
        record("obstacle2d", tmp_path / "o.h5", n_demos=0)
    proc = run_cli("record", "obstacle2d", "--n-test", "-2", "--out", str(tmp_path / "c.h5"))
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "--n-test -2" in proc.stderr


def _gain_file(path: Path) -> Path:
    """Demos y = g sin(pi s) + 0.3 sin(2 pi s) at phase s, gains g in [1, 3] (2.2 valid): linear in gamma."""
    from cnmp_cli.data.format import Channel, Demo, DemoWriter

    with DemoWriter(
        path, [Channel("y", 1, "motor"), Channel("gain", 1, "param")], {"name": "gain"}
    ) as writer:
        for gain, split in [
            (1, "train"),
            (1.5, "train"),
            (2, "train"),
            (2.5, "train"),
            (3, "train"),
            (2.2, "valid"),
        ]:
            t = np.linspace(0.0, 2.0, 101)
            y = gain * np.sin(np.pi * t / 2) + 0.3 * np.sin(np.pi * t)
            writer.append(Demo("", t, {"y": y[:, None].astype(np.float32)}, params=np.array([gain])), split)
    return path


@pytest.mark.parametrize("trend", [True, False])
def test_with_the_param_trend_a_cnmp_extrapolates_in_gamma_and_without_it_it_does_not(tmp_path, trend):
    from cnmp_cli import Observation, Predictor

    path = _gain_file(tmp_path / "gain.h5")
    overrides = [
        f"data={path}",  # the file records the task name gain; the packaged defaults
        f"run_dir={tmp_path / 'runs'}",
        "trainer.steps=800",
        "trainer.beta_nll=1.0",
        f"model.param_trend={str(trend).lower()}",
        "model.prior=none",  # the gamma trend alone, against the thesis's standardization
    ]
    predictor = Predictor.load(train(*compose_config(overrides), overrides).run_dir)
    assert (predictor.spec.norm.trend_coef is not None) == trend
    phase = np.linspace(0.0, 1.0, 50)
    start = [Observation(0.0, {"y": np.array([0.0])})]
    error = {}
    for gain in (2.2, 4.0):
        truth = gain * np.sin(np.pi * phase) + 0.3 * np.sin(2 * np.pi * phase)
        mean = predictor.predict(start, phase, params=np.array([gain])).mean[:, 0]
        error[gain] = np.abs(mean - truth).max()
    assert error[2.2] < 0.05  # both fit inside the demonstrated gains
    # an observation reaches the network as its sample reached it in training (the trend at its phase)
    demo = load_demos(path).split("valid")[0]
    spec, k = predictor.spec, 37
    seen = DemoTensors([demo], spec).sm[0, k].numpy()
    gamma = spec.norm.params(demo.params)
    observed, _ = predictor._normalize(Observation(float(demo.phase()[k]), {"y": demo.obs["y"][k]}), gamma)
    np.testing.assert_allclose(observed, seen, atol=1e-5)
    if trend:  # a third beyond the largest gain: still within 5 % of its amplitude
        assert error[4.0] < 0.2
    else:  # the plain standardization leaves the ReLU network to extrapolate: it falls short
        assert error[4.0] > 0.2


def test_the_packaged_conf_folder_is_never_layered_over_itself_as_a_users(monkeypatch):
    """``cnmp`` run at the top of its checkout, where ``./conf`` is the packaged folder, or given it as
    ``--config-dir``, composes the packaged configs alone."""
    from cnmp_cli.config import CONF_DIR, user_config_dir

    monkeypatch.chdir(CONF_DIR.parent)
    assert Path("conf").resolve() == CONF_DIR and user_config_dir() is None
    assert user_config_dir(CONF_DIR) is None


def test_patience_stops_where_the_full_run_went_that_many_validations_without_a_new_best(
    obstacle_file, tmp_path
):
    every = ["trainer.steps=1200", "trainer.val_every=50", "trainer.checkpoint_every=1200"]
    full = train(*small(obstacle_file, tmp_path / "full", *every))
    rows = list(csv.DictReader((full.run_dir / "metrics.csv").open()))
    patience, best, best_step, expected = 2, float("inf"), 0, None
    for r in rows:  # where the rule stops the full run's own validations
        step, val = int(r["step"]), float(r["val_mae"])
        if val < best:
            best, best_step = val, step
        if step - best_step >= patience * 50:
            expected = step
            break
    assert expected is not None and expected < 1200  # the full run had such a stretch: the test can bite
    early = train(*small(obstacle_file, tmp_path / "early", *every, f"trainer.patience={patience}"))
    assert early.steps == expected and early.best_step == best_step
    assert early.best_val_mae == pytest.approx(best, rel=1e-5)  # (metrics.csv keeps 6 digits)
    kept = list(csv.DictReader((early.run_dir / "metrics.csv").open()))
    assert [(r["step"], r["val_mae"]) for r in kept] == [(r["step"], r["val_mae"]) for r in rows[: len(kept)]]
    wf, we = load_file(full.run_dir / "model.safetensors"), load_file(early.run_dir / "model.safetensors")
    assert all(torch.equal(wf[k], we[k]) for k in wf) == (full.best_step == best_step)
    assert json.loads((early.run_dir / "last.json").read_text())["info"]["step"] == expected
    # resumed without patience, it goes on exactly as the full run went on, to the same last weights
    resume = [f"trainer.resume={early.run_dir}", "trainer.patience=null"]
    again = train(*compose_config(resume), resume)
    resumed = list(csv.DictReader((early.run_dir / "metrics.csv").open()))
    assert again.steps == 1200 and [(r["step"], r["val_mae"]) for r in resumed] == [
        (r["step"], r["val_mae"]) for r in rows
    ]
    wf, wa = load_file(full.run_dir / "last.safetensors"), load_file(early.run_dir / "last.safetensors")
    assert all(torch.equal(wf[k], wa[k]) for k in wf)


def test_the_runs_of_a_setting_come_in_the_order_of_their_jobs_not_as_they_finished(tmp_path):
    """sweep.csv lists its jobs as they finished; a study's per-seed cells follow the jobs (the seeds)."""
    from cnmp_cli.sweep_table import run_groups

    sweep = tmp_path / "sweep.csv"
    sweep.write_text(
        "job,overrides,best_val_mae,best_step,wall_s,run_dir\n"
        "1,task=obstacle2d trainer.seed=1 model.hidden=8,0.2,10,1.0,run-1\n"
        "2,task=obstacle2d trainer.seed=0 model.hidden=16,0.3,10,1.0,run-2\n"
        "0,task=obstacle2d trainer.seed=0 model.hidden=8,0.1,10,1.0,run-0\n"
    )
    assert run_groups([sweep]) == {"model.hidden=8": ["run-0", "run-1"], "model.hidden=16": ["run-2"]}
