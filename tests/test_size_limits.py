"""Every size a user gives is estimated and refused up front (issue 52, item 12): one ``error:`` line
naming the flag and the estimate, exit status 2, well under two seconds, nothing written and no work
started; and every size-like flag of every CLI is either bounded by a case here or exempt with a reason.

The estimates live in ``sonarsim.core.limits``, ``learn.core.limits`` and ``planning.limits``; docs/limits.md
tabulates them and the cases below."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import pytest

from sonarsim.core.shipped import assets_dir

ASSETS = assets_dir()
GMVATR = str(ASSETS / "classifiers" / "gmvatr-avg.pt")
GMVATR_TABLE = str(ASSETS / "features" / "gmvatr-avg.test-features.npz")
BIG = "1000000000000"
TRAIN_POLICY = (f"train-policy --classifier {GMVATR} --features-train {GMVATR_TABLE} --features-val {GMVATR_TABLE} "
                "--device cpu --out {o}/p.pt")
TRAIN = "train --model sv --data {d}/toy.zarr --out {o}/m.pt --device cpu"
TRAIN_GROUP = "train-group --models sv --seeds 0 --data {d}/toy.zarr --out-dir {o}/group --device cpu"
LINE = "swath --out {o}/s.zarr --line 10 10 200 200 --device cpu"
LONG_LINE = "swath --out {o}/s.zarr --line 0 10 1200 10 --device cpu"  # the paper's survey line

# (cli, argv with {d} the inputs and {o} a fresh output folder, the flag it bounds, words in the message)
CASES = [
    pytest.param("sonarsim", LINE + " --region 200 200 0 0", "--region", "region", id="swath-region-inverted"),
    pytest.param("sonarsim", LINE + " --region 0 0 0 0", "--region", "region", id="swath-region-empty"),
    pytest.param("sonarsim", LINE + " --speed-mps 1e-9", "--speed-mps", "memory", id="swath-speed-tiny"),
    pytest.param("sonarsim", LINE + " --block-pings 1000000", "--block-pings", "memory", id="swath-block-pings"),
    pytest.param("sonarsim", LINE + f" --targets {BIG}", "--targets", "memory", id="swath-targets"),
    pytest.param("sonarsim", LONG_LINE + " --rays-per-bin 1000000", "--rays-per-bin", "7-day", id="swath-rays-per-bin"),
    pytest.param("sonarsim", LONG_LINE + " --along-track-rays 1000000", "--along-track-rays", "7-day",
                 id="swath-along-track-rays"),
    pytest.param("sonarsim", LINE + " --range-m 1000000 --bin-size-m 100", "--range-m", "memory", id="swath-range-huge"),
    pytest.param("sonarsim", LINE + " --bin-size-m 1e-9", "--bin-size-m", "bins", id="swath-bin-size-tiny"),
    pytest.param("sonarsim", LINE + f" --altitude-m {BIG}", "--altitude-m", "altitude", id="swath-altitude-huge"),
    pytest.param("sonarsim", "swath --out {o}/s.zarr --line 0 0 1e12 0 --region 0 -1 1e12 1 --device cpu", "--line",
                 "memory", id="swath-line-huge"),
    pytest.param("sonarsim", LINE + " --mosaic {o}/m.png --mosaic-resolution-m 1e-9", "--mosaic-resolution-m", "mosaic",
                 id="swath-mosaic-huge"),
    pytest.param("sonarsim", "swath --out {o}/s.zarr --plan {d}/huge-plan.json --device cpu", "--plan", "memory",
                 id="swath-plan-file-targets"),
    pytest.param("sonarsim", f"dataset --out {{o}}/ds --targets {BIG} --device cpu", "--targets", "memory",
                 id="dataset-targets"),
    pytest.param("sonarsim", f"dataset --out {{o}}/ds --views {BIG} --device cpu", "--views", "--views", id="dataset-views"),
    pytest.param("sonarsim", "dataset --out {o}/ds --rays-per-bin 100000 --device cpu", "--rays-per-bin", "7-day",
                 id="dataset-rays-per-bin"),
    pytest.param("sonarsim", "dataset --out {o}/ds --along-track-rays 100000 --device cpu", "--along-track-rays", "7-day",
                 id="dataset-along-track-rays"),
    pytest.param("sonarsim", f"dataset --out {{o}}/ds --targets 4 --workers {BIG} --device cpu", "--workers", "memory",
                 id="dataset-workers"),
    pytest.param("learn", TRAIN + " --encoder-widths 100000,100000,100000,100000", "--encoder-widths", "memory",
                 id="train-encoder-widths"),
    pytest.param("learn", TRAIN + f" --encoder-blocks {BIG},2,2,2", "--encoder-blocks", "memory", id="train-encoder-blocks"),
    pytest.param("learn", TRAIN + f" --augment-ops {BIG}", "--augment-ops", "memory", id="train-augment-ops"),
    pytest.param("learn", TRAIN + f" --batch-size {BIG}", "--batch-size", "memory", id="train-batch-size"),
    pytest.param("learn", TRAIN + f" --workers {BIG}", "--workers", "memory", id="train-workers"),
    pytest.param("learn", TRAIN + f" --epochs {BIG}", "--epochs", "7-day", id="train-epochs"),
    pytest.param("learn", TRAIN_GROUP + " --encoder-widths 100000,100000,100000,100000", "--encoder-widths", "memory",
                 id="train-group-encoder-widths"),
    pytest.param("learn", TRAIN_GROUP + f" --encoder-blocks {BIG},2,2,2", "--encoder-blocks", "memory",
                 id="train-group-encoder-blocks"),
    pytest.param("learn", TRAIN_GROUP + f" --augment-ops {BIG}", "--augment-ops", "memory", id="train-group-augment-ops"),
    pytest.param("learn", TRAIN_GROUP + f" --batch-size {BIG}", "--batch-size", "memory", id="train-group-batch-size"),
    pytest.param("learn", TRAIN_GROUP + f" --workers {BIG}", "--workers", "memory", id="train-group-workers"),
    pytest.param("learn", TRAIN_GROUP + f" --epochs {BIG}", "--epochs", "7-day", id="train-group-epochs"),
    pytest.param("learn", TRAIN_POLICY + f" --steps {BIG}000", "--steps", "7-day", id="train-policy-steps"),
    pytest.param("learn", TRAIN_POLICY + f" --gradient-steps {BIG}", "--gradient-steps", "7-day",
                 id="train-policy-gradient-steps"),
    pytest.param("learn", TRAIN_POLICY + f" --buffer-size {BIG}", "--buffer-size", "memory", id="train-policy-buffer"),
    pytest.param("learn", TRAIN_POLICY + f" --envs {BIG}", "--envs", "--envs x --n-step", id="train-policy-envs"),
    pytest.param("learn", TRAIN_POLICY + f" --hidden {BIG}", "--hidden", "memory", id="train-policy-hidden"),
    pytest.param("learn", TRAIN_POLICY + f" --batch-size {BIG}", "--batch-size", "memory", id="train-policy-batch"),
    pytest.param("learn", TRAIN_POLICY + f" --updates-per-iteration {BIG}", "--updates-per-iteration", "7-day",
                 id="train-policy-updates"),
    pytest.param("learn", TRAIN_POLICY + f" --n-step {BIG}", "--n-step", "must hold --n-step iterations", id="train-policy-n-step"),
    pytest.param("learn", f"summary --runs {{d}} --out {{o}}/s.json --resamples {BIG}", "--resamples", "memory",
                 id="summary-resamples"),
    pytest.param("learn", f"compare --policy {GMVATR} --features-val {GMVATR_TABLE} --features-test {GMVATR_TABLE} "
                 f"--json {{o}}/c.json --resamples {BIG}", "--resamples", "memory", id="compare-resamples"),
    pytest.param("planning", f"survey --view-count {BIG} --out {{o}}/s.json", "--view-count", "memory",
                 id="survey-view-count"),
    pytest.param("planning", f"survey --target-count {BIG} --out {{o}}/s.json", "--target-count", "memory",
                 id="survey-target-count"),
    pytest.param("planning", f"survey --surveys {BIG} --out {{o}}/s.json", "--surveys", "7-day", id="survey-surveys"),
    pytest.param("planning", f"survey --seeds {BIG} --out {{o}}/s.json", "--seeds", "7-day", id="survey-seeds"),
    pytest.param("planning", f"survey --nadir-gap-m {BIG} --out {{o}}/s.json", "--nadir-gap-m", "nadir",
                 id="survey-nadir-gap"),
    pytest.param("planning", f"swath-plan --target-count {BIG} --out {{o}}/p.json", "--target-count", "memory",
                 id="swath-plan-target-count"),
    pytest.param("planning", f"evaluate --view-count {BIG} --out {{o}}/ev", "--view-count", "memory",
                 id="evaluate-view-count"),
    pytest.param("planning", f"evaluate --target-count {BIG} --out {{o}}/ev", "--target-count", "memory",
                 id="evaluate-target-count"),
    pytest.param("planning", f"evaluate --surveys {BIG} --out {{o}}/ev", "--surveys", "7-day", id="evaluate-surveys"),
    pytest.param("planning", f"evaluate --seeds {BIG} --out {{o}}/ev", "--seeds", "7-day", id="evaluate-seeds"),
    pytest.param("planning", f"evaluate --views live --live-image-size {BIG} --out {{o}}/ev", "--live-image-size", "7-day",
                 id="evaluate-live-image-size"),
    pytest.param("planning", "evaluate --views live --live-rays-per-bin 100000 --out {o}/ev", "--live-rays-per-bin",
                 "7-day", id="evaluate-live-rays"),
    pytest.param("planning", "evaluate --views live --live-along-track-rays 100000 --out {o}/ev",
                 "--live-along-track-rays", "7-day", id="evaluate-live-along-track-rays"),
    pytest.param("planning", f"evaluate --workers {BIG} --out {{o}}/ev", "--workers", "memory", id="evaluate-workers"),
    pytest.param("learn", f"diagnose --checkpoint {{d}}/none.pt --data {{d}}/toy.zarr --draws {BIG} --out {{o}}/d.json "
                 "--view-count 1.3 --device cpu", "--draws", "memory", id="diagnose-draws"),
    pytest.param("learn", f"policy-features --checkpoint {{d}}/none.pt --data {{d}}/toy.zarr --targets {BIG} "
                 "--out {o}/p.npz --device cpu", "--targets", "memory", id="policy-features-targets"),
    pytest.param("learn", f"diagnose --checkpoint {{d}}/none.pt --data {{d}}/toy.zarr --resamples {BIG} "
                 "--out {o}/d.json --view-count 1.3 --device cpu", "--resamples", "memory", id="diagnose-resamples"),
]

EXEMPT = {
    # (subcommand, flag): why a huge (or tiny) value needs no estimate
    ("render", "--theta"): "an angle [deg], not a size",
    ("render", "--yaw"): "an angle [deg], not a size",
    ("render", "--dims"): "metres, not a count (the meshes keep their vertices); a scene reaching the sonar is "
                          "refused when it is built, before any ray is cast",
    ("gallery", "--scale"): "choices 1..4",
    ("dataset", "--class-weights"): "relative frequencies: only their ratios count, the sum is checked finite",
    ("dataset", "--noise-level"): "an intensity, not a size",
    ("dataset", "--size-spread"): "a factor on target sizes [m]; the meshes keep their vertex count",
    ("dataset", "--tilt-scale"): "a factor on angles, not a size",
    ("dataset", "--burial"): "a fraction of the target's height",
    ("dataset", "--terrain-amplitude-scale"): "a factor on relief heights [m]; the grid keeps its size",
    ("dataset", "--mu-jitter"): "a factor on backscatter strengths",
    ("dataset", "--view-noise"): "noise intensities, not sizes",
    ("dataset", "--batch"): "targets per launch, capped at the store's targets",
    ("dataset", "--gpus-per-worker"): "a share of a GPU, checked in (0, 1]",
    ("dataset", "--shard-targets"): "checked in 0..1024 when the store is laid out, before any rendering",
    ("verify", "--samples"): "targets rendered again, capped at the store's targets",
    ("swath", "--png-line"): "must name one of the survey's lines",
    ("train", "--time-limit"): "a bound on the run itself",
    ("train", "--lr"): "a rate, not a size",
    ("train", "--weight-decay"): "a coefficient, not a size",
    ("train", "--knn-k"): "neighbours per view, capped at the graph's views minus one",
    ("train", "--dropout"): "a probability, not a size",
    ("train", "--augment-magnitude"): "checked in [0, 1]",
    ("train", "--max-targets"): "only ever lowers the targets read",
    ("train", "--patience"): "epochs, bounded by --epochs",
    ("train", "--min-delta"): "an accuracy difference, not a size",
    ("train", "--min-epochs"): "epochs, bounded by --epochs",
    ("train-group", "--time-limit"): "a bound on the run itself",
    ("train-group", "--lr"): "a rate, not a size",
    ("train-group", "--weight-decay"): "a coefficient, not a size",
    ("train-group", "--knn-k"): "neighbours per view, capped at the graph's views minus one",
    ("train-group", "--dropout"): "a probability, not a size",
    ("train-group", "--augment-magnitude"): "checked in [0, 1]",
    ("train-group", "--max-targets"): "only ever lowers the targets read",
    ("train-group", "--patience"): "epochs, bounded by --epochs",
    ("train-group", "--min-delta"): "an accuracy difference, not a size",
    ("train-group", "--min-epochs"): "epochs, bounded by --epochs",
    ("train-group", "--train-targets"): "only ever lowers the train targets read",
    ("train-group", "--models"): "names of models, each listed once (a repeat is refused)",
    ("train-group", "--seeds"): "seeds, not sizes; each listed once (a repeat is refused)",

    ("evaluate", "--batch-size"): "a batch never holds more than the split, which is read anyway",
    ("export-features", "--batch-size"): "a batch never holds more than the split, which is read anyway",
    ("headroom", "--batch-size"): "a batch never holds more than the split, which is read anyway",
    ("train-policy", "--time-limit"): "a bound on the run itself",
    ("train-policy", "--lr"): "a rate, not a size",
    ("train-policy", "--gamma"): "a discount, not a size",
    ("train-policy", "--tau"): "a blend factor, not a size",
    ("train-policy", "--target-sync-steps"): "an interval: a large one only makes the sync rarer",
    ("train-policy", "--learning-starts"): "steps before the first update, bounded by --steps",
    ("train-policy", "--exploration-steps"): "a schedule length: a large one only slows epsilon's decay",
    ("train-policy", "--exploration-fraction"): "a fraction of the planned steps",
    ("train-policy", "--start-epsilon"): "a probability, not a size",
    ("train-policy", "--end-epsilon"): "a probability, not a size",
    ("train-policy", "--log-every"): "an interval: a large one only logs less",
    ("train-policy", "--eval-every"): "an interval: a large one only evaluates less",
    ("train-policy", "--plateau-patience"): "evaluations without progress, bounded by the run's length",
    ("train-policy", "--plateau-min-delta"): "a return difference, not a size",
    ("train-policy", "--encode-batch-size"): "a batch never holds more than the split, which is read anyway",
    ("evaluate-policy", "--episodes"): "capped at the table's episodes",
    ("evaluate-policy", "--encode-batch-size"): "a batch never holds more than the split, which is read anyway",
    ("survey", "--k"): "views per target, at most --view-count",
    ("survey", "--speed-mps"): "a speed: the simulated times scale with it, the computation does not",
    ("survey", "--vertical-speed-mps"): "a speed: the simulated times scale with it, the computation does not",
    ("evaluate", "--gpus-per-worker"): "a share of a GPU, checked in (0, 1]",
    ("survey-views", "--rows"): "capped at the feature table's rows",
    ("render", "--pitch"): "an angle [deg], not a size",
    ("render", "--roll"): "an angle [deg], not a size",
    ("render", "--burial"): "metres, checked against the target's height",
    ("swath", "--origin"): "latitude and longitude [deg], checked in range",
    ("sensors", "--depth-m"): "a property of the water for the absorption formula, not a size",
    ("sensors", "--salinity-psu"): "a property of the water for the absorption formula, not a size",
    ("sensors", "--temperature-c"): "a property of the water for the absorption formula, not a size",
    ("import", "--temperature-c"): "a property of the water (the recording's sound speed), not a size",
    ("train", "--train-targets"): "only ever lowers the targets trained on",
    ("ablate", "--batch-size"): "a batch never holds more than the split, which is read anyway",
    ("diagnose", "--batch-targets"): "targets per render launch, capped at the split's targets",
    ("diagnose", "--max-targets"): "only ever lowers the targets read",
    ("diagnose", "--view-count"): "views per episode in the ceiling's formula, a number, not a size",
    ("policy-features", "--seed-offset"): "the first target index: it moves the range drawn, not its size",
    ("policy-features", "--chunk-targets"): "targets per render launch, capped at --targets",
}
"""Size-like flags that need no estimate, each with its reason (seeds are bounded by their type)."""


def _sonarsim(argv):
    from sonarsim.cli import main

    return main(argv)


def _learn(argv):
    from learn.cli.main import main

    return main(argv)


def _planning(argv):
    from planning.cli import main

    return main(argv)


CLIS = {"sonarsim": _sonarsim, "learn": _learn, "planning": _planning}


def _parsers():
    """(subcommand parser name, parser) of every subcommand of every CLI."""
    from learn.cli.main import build_parser as learn_parser
    from learn.cli.policy import build_parser as policy_parser
    from planning.cli import build_parser as planning_parser
    from sonarsim.cli import build_parser as sonarsim_parser

    for build in (sonarsim_parser, learn_parser, policy_parser, planning_parser):
        for action in build()._actions:
            if isinstance(action, argparse._SubParsersAction):
                yield from action.choices.items()


def _size_like_flags() -> set[tuple[str, str]]:
    """(subcommand, flag) of every option parsed as a number (int, float or a project number type),
    seeds excepted (bounded by their type)."""
    from sonarsim.core.argtypes import path_text, seed

    flags = set()
    for name, parser in _parsers():
        for action in parser._actions:
            if not action.option_strings or action.type in (None, str, Path, seed, path_text):
                continue
            flags.add((name, action.option_strings[0]))
    return flags


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """A toy store and a plan file asking for 10^12 random targets (``swath --plan`` hung on it)."""
    from test_learn_data import make_toy_store

    root = tmp_path_factory.mktemp("size-inputs")
    make_toy_store(root / "toy.zarr", target_count=5)
    (root / "huge-plan.json").write_text('{"lines": [{"start_xy_m": [10, 10], "end_xy_m": [100, 10]}], '
                                         f'"target_count": {BIG}}}')
    return root


def _refuse_the_work(monkeypatch) -> None:
    """Every job entry point fails the test if reached: a refusal must come before any work."""
    import learn.rl.dqn  # the modules whose attributes are patched
    import learn.rl.dqn_group
    import learn.analysis.paired
    import learn.analysis.summary
    import learn.classifiers.train
    import planning.cli
    import planning.evaluation.experiment
    import planning.evaluation.survey_plan
    import sonarsim.dataset._ray
    import sonarsim.dataset.generate
    import sonarsim.survey.spec
    import sonarsim.survey.store

    def started(*args, **kwargs):
        raise AssertionError("the job started: its size was not refused first")

    for module, name in ((sonarsim.survey.store, "render_survey"), (sonarsim.dataset.generate, "generate_dataset"),
                         (sonarsim.dataset._ray, "import_ray"), (learn.classifiers.train, "train"),
                         (learn.rl.dqn, "train_dqn"), (learn.rl.dqn_group, "train_dqn_group"), (learn.analysis.paired, "compare"), (learn.analysis.summary, "write_summary"),
                         (planning.cli, "evaluate"), (planning.evaluation.experiment, "run_tables"),
                         (planning.evaluation.survey_plan, "write_lawnmower_plan")):
        monkeypatch.setattr(module, name, started)
    draw = sonarsim.survey.spec.draw_survey_targets

    def draw_few(rng, count, *args, **kwargs):
        if count > 10**6:
            started()
        return draw(rng, count, *args, **kwargs)

    monkeypatch.setattr(sonarsim.survey.spec, "draw_survey_targets", draw_few)


@pytest.mark.parametrize("cli, argv, flag, words", CASES)
def test_size_is_refused_up_front(cli, argv, flag, words, inputs, tmp_path, monkeypatch, capsys):
    """One ``error:`` line naming the flag (or the plan's field) and the estimate, exit 2, in under two
    seconds once the CLI is imported, before any work and with nothing written (before the fix: a
    traceback, an allocation of terabytes, or a job running for minutes to years)."""
    _refuse_the_work(monkeypatch)
    run = CLIS[cli]
    try:  # imports and the kernel cache out of the timing: what is timed is the check
        run(["--help"])
    except SystemExit:
        pass
    capsys.readouterr()
    started = time.perf_counter()
    try:
        code = run(argv.format(d=inputs, o=tmp_path).split())
    except SystemExit as exit_:  # argparse's usage errors
        code = exit_.code
    elapsed_s = time.perf_counter() - started
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert words in lines[0] and "Traceback" not in err, lines[0]
    if words in ("memory", "7-day"):  # an estimate: the flag (or the plan's field) is named
        named = {"--plan": "the plan's target_count", "--line": "line(s) of"}.get(flag, flag)  # the plan's field; the lines
        assert named in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == []
    assert elapsed_s < 2.0


def test_a_bad_ray_address_fails_in_seconds(tmp_path, monkeypatch, capsys):
    """``dataset --ray bogus:1`` and an address where nothing listens are refused in seconds with one
    line, before Ray is imported (before the fix: ray.init retried for 300 s and more)."""
    import sonarsim.dataset._ray
    from sonarsim.cli import main

    def reached_ray():
        raise AssertionError("Ray was imported: the address was not checked first")

    monkeypatch.setattr(sonarsim.dataset._ray, "import_ray", reached_ray)
    for address, words in (("bogus:1", "no Ray cluster answers at bogus:1"), ("127.0.0.1:1", "Connection refused"),
                           ("nonsense", "HOST:PORT")):
        started = time.perf_counter()
        code = main(f"dataset --out {tmp_path}/ds --targets 2 --ray {address} --device cpu".split())
        elapsed_s = time.perf_counter() - started
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and words in err, err
        assert elapsed_s < 10.0
    assert list(tmp_path.iterdir()) == []


def test_every_size_like_flag_is_bounded_or_exempt():
    """Every numeric option of every CLI (sonarsim, learn, learn.cli.policy, planning) is bounded by
    a refusal case above or listed as exempt with its reason; no flag is both, and no exemption
    names a flag that no longer exists. A new size flag fails here until it is estimated."""
    flags = _size_like_flags()
    bounded = set()
    for case in CASES:
        cli, argv, flag, _ = case.values
        subcommand = argv.split()[0]
        bounded.add((subcommand, flag))
    bounded.discard(("swath", "--plan"))  # a file, not a numeric flag: its target count is covered
    missing = sorted(flags - bounded - set(EXEMPT))
    assert not missing, f"size-like flags with neither a refusal case nor an exemption: {missing}"
    assert not bounded & set(EXEMPT), sorted(bounded & set(EXEMPT))
    assert not set(EXEMPT) - flags, f"exemptions of flags that do not exist: {sorted(set(EXEMPT) - flags)}"
    assert not bounded - flags, f"cases of flags that do not exist: {sorted(bounded - flags)}"
    assert all(reason.strip() for reason in EXEMPT.values())


def test_estimates_pass_the_paper_jobs_and_scale():
    """The paper's jobs pass (the whole lawnmower on a CPU, the shipped encoder, a default V-QF run,
    3 x 100 surveys of 16 targets x 6 views); the swath estimate's work grows linearly with the
    rays and its memory with the targets; the encoder's weight count is the built encoder's."""
    from learn.core.config import EncoderConfig
    from learn.rl.dqn import DQNConfig
    from learn.classifiers.encoder import CompactResNet
    from learn.core.limits import check_model_memory, check_policy_job, encoder_parameter_count
    from planning.config import SurveyConfig
    from planning.evaluation.survey_plan import check_plan_size
    from planning.limits import check_survey_size
    from sonarsim.core.limits import check_swath_job, swath_estimate
    from sonarsim.survey.spec import SwathConfig

    lines = [1200.0] * 12
    check_swath_job(SwathConfig(), line_lengths_m=lines, target_count=16, device_kind="cpu")
    check_plan_size(SurveyConfig.from_preset("paper"))
    check_survey_size(SurveyConfig.from_preset("paper"), seeds=3, surveys=100)
    check_model_memory(EncoderConfig(), batch_views=64 * 6, image_shape=(120, 120), device="cpu", augment_ops=2)
    check_policy_job(DQNConfig(device="cpu"), view_count=6)
    one = swath_estimate(SwathConfig(), line_lengths_m=lines, target_count=16, device_kind="cpu", cpu_cores=2)
    two = swath_estimate(SwathConfig(rays_per_bin=4), line_lengths_m=lines, target_count=16, device_kind="cpu",
                         cpu_cores=2)
    many = swath_estimate(SwathConfig(), line_lengths_m=lines, target_count=16_016, device_kind="cpu", cpu_cores=2)
    assert two.duration_s == pytest.approx(2 * one.duration_s)
    assert many.memory_bytes - one.memory_bytes == pytest.approx(16_000 * 1000)
    # survey physics 'physical-2' holds the specular energy and a noise floor per block cell too
    glint = swath_estimate(SwathConfig(physics_version="physical-2"), line_lengths_m=lines, target_count=16,
                           device_kind="cpu", cpu_cores=2)
    cells = SwathConfig().block_pings * 2 * SwathConfig().bin_count
    assert glint.memory_bytes - one.memory_bytes == pytest.approx(cells * (4 + 8 + 4))
    for widths, blocks in (((16, 32, 64, 96), (2, 2, 2, 2)), ((8, 8), (1, 3)), ((32,), (2,))):
        model = CompactResNet(widths, blocks)
        conv_weights = sum(p.numel() for p in model.parameters() if p.dim() == 4)
        count = encoder_parameter_count(EncoderConfig(stage_widths=widths, stage_blocks=blocks))
        assert count == conv_weights <= sum(p.numel() for p in model.parameters())


def test_the_region_is_checked_before_targets_are_drawn():
    """A plan whose region is empty or inverted is refused by name, and a small region still takes
    its random targets inside it (before the fix: numpy's ``high - low < 0`` ValueError)."""
    from sonarsim.core.errors import ConfigError
    from sonarsim.survey.spec import spec_from_dict

    line = [{"start_xy_m": [0.5, 1.0], "end_xy_m": [2.5, 1.0]}]
    for region in ([200, 200, 0, 0], [0, 0, 0, 0]):
        with pytest.raises(ConfigError, match="region"):
            spec_from_dict({"lines": line, "region_m": region, "target_count": 4})
    spec = spec_from_dict({"lines": line, "region_m": [0, 0, 3, 3], "target_count": 8})
    xs, ys = [t.x_m for t in spec.targets], [t.y_m for t in spec.targets]
    assert len(spec.targets) == 8 and 0 < min(xs) < max(xs) < 3 and 0 < min(ys) < max(ys) < 3
    with pytest.raises(ConfigError, match="target_count"):
        spec_from_dict({"lines": line, "target_count": 2.5})


def test_a_block_too_large_for_the_gpu_is_refused():
    """On a GPU the block buffers and the tile must fit its free memory too: one million pings per
    block (50 GB of buffers) pass the host check with 5 B per cell of host copies on a large host,
    but not a GPU with 40 GB free; the default block fits it."""
    from sonarsim.core.errors import ConfigError
    from sonarsim.core.limits import check_swath_job
    from sonarsim.survey.spec import SwathConfig

    lines = [1.0e6]
    huge = SwathConfig(block_pings=1_000_000)
    with pytest.raises(ConfigError, match="GPU memory"):
        check_swath_job(huge, line_lengths_m=lines, target_count=16, device_kind="cuda", device_free_bytes=40e9)
    check_swath_job(SwathConfig(), line_lengths_m=[1200.0], target_count=16, device_kind="cuda", device_free_bytes=40e9)
