"""Every experiment composes; smoke, paper and one ablation run with fast_dev_run on tiny synthetic data."""

from pathlib import Path

import pytest

from .conftest import EXPERIMENTS, TOY_OVERRIDES, compose_cfg, use_toy_data


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_composes(name, tmp_path):
    cfg = compose_cfg([f"+experiment={name}"], tmp_path)
    modules = ("CariFaceModule", "FixedDRPCAModule", "VertexPCAModule", "LandmarkPCAModule", "ERTModule", "DANModule",
               "VCNNModule")
    assert cfg.model._target_.endswith(modules if name.startswith("table2_") else ("CariFaceModule",))
    assert cfg.trainer.max_steps > 0 or name == "table2_ert"  # ERT: one epoch of one batch, nothing to step
    assert cfg.data.template == cfg.template == cfg.model.template


def test_ablations_differ_from_paper_in_one_switch(tmp_path):
    paper = compose_cfg(["+experiment=paper"], tmp_path)
    assert (paper.data.use_augmented, paper.model.pca_init, paper.model.silhouette_update) == (True, True, True)
    assert paper.model.encoder.arch == "resnet34" and paper.model.optimizer.lr == 1e-4
    assert paper.data.batch_size == 32 and paper.trainer.max_steps == 2000
    assert paper.callbacks.lambda_schedule.switch_step == 1000
    for name, key in (("ablation_noaug", "use_augmented"), ("ablation_nopca", "pca_init"),
                      ("ablation_nosil", "silhouette_update")):
        cfg = compose_cfg([f"+experiment={name}"], tmp_path)
        node = cfg.data if key == "use_augmented" else cfg.model
        assert node[key] is False


@pytest.mark.parametrize("launcher,trainer,logger", [("slurm", "ddp", "many"), ("local", "gpu", "tensorboard")])
def test_groups_compose_without_cluster(launcher, trainer, logger, tmp_path):
    cfg = compose_cfg([f"launcher={launcher}", f"trainer={trainer}", f"logger={logger}"], tmp_path)
    assert ("Slurm" in cfg.hydra.launcher._target_) == (launcher == "slurm")
    assert cfg.trainer.accelerator == "gpu"


def test_loss_weights_are_set_once_in_the_model_config(tmp_path):
    cfg = compose_cfg(["model.lambda_lan=2e-5", "model.lambda_ver=3"], tmp_path)
    assert cfg.callbacks.lambda_schedule.lambda_lan_start == 2e-5
    assert cfg.callbacks.lambda_schedule.lambda_ver == 3


def test_data_sources_share_one_base(tmp_path):
    base = compose_cfg([], tmp_path).data
    for source in ("release", "caricature_data"):
        cfg = compose_cfg([f"data={source}", "data.root=/nowhere"], tmp_path).data
        assert cfg.source == source
        same = {k for k in base if k not in ("source", "root", "template", "flip_prob", "synthetic")}
        assert {k: cfg[k] for k in same} == {k: base[k] for k in same}


def test_debug_configs_run_on_toy_data(tmp_path):
    from cariface.train import train

    cfg = use_toy_data(compose_cfg([*TOY_OVERRIDES, "debug=default"], tmp_path))
    assert cfg.task_name == "debug" and cfg.trainer.accelerator == "cpu" and not cfg.get("logger")
    metrics, objects = train(cfg)
    assert objects["trainer"].global_step == 4 and "test/nme_iod" in metrics


def test_evaluate_config_composes(tmp_path):
    cfg = compose_cfg(["ckpt_path=x.ckpt", "model.silhouette_update=false", "metrics.auc_threshold=0.08"], tmp_path,
                      config_name="evaluate")
    assert cfg.model.silhouette_update is False and cfg.callbacks.test_report.auc_threshold == 0.08


# every experiment file (glob), each on the smoke experiment's cached 16-sample set at 64 px
SLOW_EXPERIMENTS = {"ablation_noaug", "ablation_nopca"}  # the paper's network again, one switch apart


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_EXPERIMENTS else n
                                  for n in EXPERIMENTS])
def test_fast_dev_run(name, tmp_path, needs_face_model):
    from cariface.train import train

    extra = [] if name == "smoke" else [
        # the experiment's network (the paper's: ResNet-34, PCA, 500-wide basis) on tiny data,
        # batches of 2, so that one step stays short
        "data.synthetic.num_samples=16", "++data.synthetic.image_size=64", "data.image_size=64",
        "data.batch_size=2", "data.num_workers=0", "logger=none",
    ] + ([] if name == "table2_ert" else ["model.pca.max_meshes=16"])  # ERT builds no DR PCA
    if name == "table2_dan":  # its two VGG stages at the crops' 64 px (not 112) and a quarter of the width
        extra += ["model.encoder.input_size=64", "model.encoder.width=16"]
    # an experiment (appended last by +experiment=) wins over debug's settings, the command line over both
    cfg = compose_cfg([f"+experiment={name}", "debug=fdr", "trainer.accelerator=cpu", *extra], tmp_path)
    if "real_transfer" in (cfg.get("callbacks") or {}):
        # the 3D score of the dev meshes has its own tests (tests/callbacks); here it would only
        # repeat them once per experiment
        cfg.callbacks.real_transfer.mesh_reference = None
    metrics, objects = train(cfg)
    assert objects["trainer"].global_step == 1
    assert "test/nme_iod" in metrics and "baseline/mean_shape/nme_iod" in metrics
    assert (tmp_path / "metrics.json").is_file() and (tmp_path / "test_per_image.csv").is_file()


def test_paper_protocol_fitted_pca_and_last_checkpoint(tmp_path):
    """paper and its ablations: Eq. 5-fitted DRs for the PCA, the last checkpoint tested, the rebalanced lambdas
    and the contour trained by the test's rule; demo selects on val and keeps the model defaults."""
    for name in ("paper", "ablation_noaug", "ablation_nosil", "ablation_nopca", "table2_ours", "table2_drpca"):
        cfg = compose_cfg([f"+experiment={name}"], tmp_path / name)
        assert cfg.model.pca.source == "fitted" and cfg.test_ckpt == "last", name
        assert cfg.model.train_contour == "eval" and cfg.model.lambda_lan == 3e-4, name
        assert cfg.callbacks.lambda_schedule.lambda_lan_end == 3e-2, name
    demo = compose_cfg(["+experiment=demo"], tmp_path / "demo")
    assert demo.test_ckpt == "best" and demo.model.eval_contour == "visibility"
    assert demo.model.train_contour == "label" and demo.model.decoder_lr_scale == 1.0


def test_demo_uses_the_transfer_world_and_augmentation_at_a_smaller_budget(tmp_path):
    demo = compose_cfg(["+experiment=demo"], tmp_path)
    transfer = compose_cfg(["+experiment=transfer"], tmp_path)
    for cfg in (demo, transfer):
        assert cfg.data.crop_scale_jitter >= 0.2 and cfg.data.augment.style_p > 0
        # the world is synth-3's default mix: no synth knob is overridden besides size, count, the
        # clothes, the fringes, the contour-top label convention and the caricature proportions
        assert set(cfg.data.synthetic) <= {"num_samples", "seed", "image_size", "workers", "contour_top", "exaggeration",
                                           "body", "fringe"}
        assert cfg.callbacks.real_transfer.folder and cfg.callbacks.model_checkpoint.monitor == "val/nme_iod"
    assert demo.trainer.max_steps < transfer.trainer.max_steps
    from omegaconf import OmegaConf

    from cariface.model.input_spec import check_refine
    from cariface.synth.world import merge_settings

    # demo draws transfer's world at a smaller size: the real annotators' contour-top convention,
    # the caricature proportions, the same short necks and clothes, the fringes
    world = {}
    for cfg in (demo, transfer):
        knobs = {k: v for k, v in OmegaConf.to_container(cfg.data.synthetic).items()
                 if k not in ("num_samples", "seed")}
        world[cfg.task_name] = merge_settings(knobs)  # knobs the generator knows
    assert world["demo"] == world["transfer"]
    assert world["demo"]["contour_top"] == "eye_corner" and world["demo"]["body"]["collar"] > 0
    assert world["demo"]["fringe"]["p"] == 0.5
    ex = world["demo"]["exaggeration"]
    assert ex["artist"]["proportions"] > 0 and ex["augmented"]["proportions"] > 0
    assert demo.data.synthetic.num_samples < transfer.data.synthetic.num_samples
    # both train with context masks and recommend masked refinement to the Predictor: demo one pass,
    # transfer up to six, until the crop settles
    for cfg in (demo, transfer):
        assert cfg.data.augment.context_p > 0
    assert check_refine(OmegaConf.to_container(demo.model.predict_refine)) == {"passes": 1, "context": 1.0, "tol": None}
    assert check_refine(OmegaConf.to_container(transfer.model.predict_refine)) == {"passes": 6, "context": 1.0, "tol": 0.01}
    # transfer's head is good enough for a weaker mesh-fit prior and a wider shape space than the
    # default; demo keeps the defaults
    from cariface.model.input_spec import check_fit_settings

    assert check_fit_settings(OmegaConf.to_container(demo.model.predict_mesh_fit)) == {}
    assert check_fit_settings(OmegaConf.to_container(transfer.model.predict_mesh_fit)) == {"regulariser": 30.0, "directions": 160}
    # the landmark weight switches half-way, as in the paper's schedule
    for cfg in (demo, transfer):
        assert cfg.callbacks.lambda_schedule.switch_step == cfg.trainer.max_steps // 2
    # both decay the rate over their last fifth (docs/sim2real.md)
    from cariface.model.lr_schedule import check_lr_schedule, lr_factor

    for cfg in (demo, transfer):
        node = check_lr_schedule(cfg.model.lr_schedule)
        total = cfg.trainer.max_steps
        assert node["kind"] == "wsd"
        assert lr_factor(total // 2, total, node["kind"], node["warmup_steps"], node["final_ratio"],
                         node["decay_from"]) == 1.0
        assert lr_factor(total - 1, total, node["kind"], node["warmup_steps"], node["final_ratio"],
                         node["decay_from"]) == pytest.approx(node["final_ratio"])


def test_demo_and_transfer_share_one_world_preset(tmp_path):
    """The sim-to-real world is defined once (conf/data/sim2real.yaml): both recipes pick it, set
    nothing of the world but its size, and compose to the same data.synthetic block."""
    from omegaconf import OmegaConf

    demo = compose_cfg(["+experiment=demo"], tmp_path)
    transfer = compose_cfg(["+experiment=transfer"], tmp_path)
    assert demo.hydra.runtime.choices.data == transfer.hydra.runtime.choices.data == "sim2real"
    conf = Path(__file__).resolve().parents[2] / "src/cariface/conf"
    for name in ("demo", "transfer"):
        assert set(OmegaConf.load(conf / "experiment" / f"{name}.yaml").data.synthetic) == {"num_samples"}

    def world(cfg):
        return {k: v for k, v in OmegaConf.to_container(cfg.data.synthetic).items() if k != "num_samples"}

    preset = OmegaConf.load(conf / "data" / "sim2real.yaml")
    assert world(demo) == world(transfer) == OmegaConf.to_container(preset.synthetic)
    for key in ("image_size", "crop_jitter", "crop_scale_jitter"):
        assert demo.data[key] == transfer.data[key] == preset[key]
    for key in ("style_p", "rotate"):
        assert demo.data.augment[key] == transfer.data.augment[key] == preset.augment[key]


def test_experiment_settings_reads_a_recipes_world(tmp_path):
    from omegaconf import OmegaConf

    from cariface.synth.world import experiment_settings, merge_settings

    transfer = compose_cfg(["+experiment=transfer"], tmp_path)
    got = experiment_settings("transfer")
    assert got["exaggeration"] == OmegaConf.to_container(transfer.data.synthetic.exaggeration)
    assert not {"num_samples", "seed", "workers"} & set(got)
    assert merge_settings(got)["contour_top"] == "eye_corner"
    with pytest.raises(FileNotFoundError, match="no_such_recipe"):
        experiment_settings("no_such_recipe")
