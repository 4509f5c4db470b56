import numpy as np
import pytest
import torch

from vtdexmanip.models.encoders import method_table
from vtdexmanip.models.methods import METHODS, get_method
from vtdexmanip.rl.train import RunConfig, Trainer

pytestmark = pytest.mark.filterwarnings("ignore:.*RANDOM weights.*")


def test_registry_has_the_18_methods():
    assert len(METHODS) == 18
    names = {m.display for m in METHODS.values()}
    for expected in ("VT-JointPretrain", "V-Pretrain+T-Pretrain", "V-Pretrain", "T-Pretrain", "V-MVP", "V-Voltron",
                     "V-R3M", "V-CLIP", "V-ResNet", "V-MVP+T", "V-Voltron+T", "V-R3M+T", "V-CLIP+T", "V-ResNet+T",
                     "V+T", "V", "T", "Base"):
        assert expected in names
    assert get_method("VT-JointPretrain").name == "vt_joint_pretrain"
    assert get_method("V+T").name == "v_t"
    with pytest.raises(ValueError, match="unknown method"):
        get_method("vt_jointpretrain_typo")
    rows = {r["method"]: r for r in method_table()}
    assert rows["vt_joint_pretrain"]["joint_pretraining"] and rows["vt_joint_pretrain"]["frozen"]
    assert not rows["v"]["frozen"] and not rows["v"]["pretrained"]
    assert rows["base"]["weights"] == "not needed"


def _trainer(tmp_path, method, monkeypatch, **kw):
    import vtdexmanip.rl.train as tr

    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(
        tr.PRESETS["quick"], num_steps_per_env=4, num_mini_batches=2, num_learning_epochs=1, hidden_dims=(32,)))
    cfg = RunConfig(method=method, num_envs=2, nthread=1, out=str(tmp_path / method), image_size=32,
                    random_weights=True, **kw)
    return Trainer(cfg, quiet=True)


def test_missing_weights_are_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("VTDEX_WEIGHTS_DIR", str(tmp_path / "empty"))
    import vtdexmanip.rl.train as tr

    cfg = RunConfig(method="vt_joint_pretrain", num_envs=2, nthread=1, out=str(tmp_path / "r"), image_size=32)
    with pytest.raises(FileNotFoundError, match=r"vt_mae.*--weights vt_mae=PATH"):
        tr.Trainer(cfg, quiet=True)


@pytest.mark.parametrize("method", ["vt_joint_pretrain", "v_pretrain_t_pretrain", "t_pretrain", "v", "v_t", "t",
                                    "base"])
def test_ppo_iterations_and_frozen_encoders(tmp_path, monkeypatch, method):
    trainer = _trainer(tmp_path, method, monkeypatch)
    pipe = trainer.vec.pipeline
    frozen_before = {k: v.clone() for k, v in pipe.state_dict().items()}
    actor_before = {k: v.clone() for k, v in trainer.alg.actor.state_dict().items()}
    obs = trainer.vec.get_observations()
    assert set(obs.keys()) == set(trainer.groups) | set(trainer.critic_groups)
    if get_method(method).needs_images and get_method(method).frozen:
        assert "image" not in obs.keys()  # the buffer holds features, not images
    trainer.train(2)
    assert trainer.iteration == 2
    for k, v in pipe.state_dict().items():
        torch.testing.assert_close(v, frozen_before[k], rtol=0, atol=0)
    after = trainer.alg.actor.state_dict()
    changed = [k for k in after if not torch.equal(after[k], actor_before[k])]
    assert any(k.startswith("mlp") for k in changed)
    if method != "base":
        assert any(k.startswith("state_enc") for k in changed)
    if method in ("v", "v_t"):
        assert any(k.startswith("branches.image.net") for k in changed)  # trained end to end


@pytest.mark.parametrize("method", ["v_resnet", "vt_voltron"])
def test_public_backbone_methods_train(tmp_path, monkeypatch, method):
    trainer = _trainer(tmp_path, method, monkeypatch)
    obs = trainer.vec.get_observations()
    assert "vis_feat" in obs.keys() and "image" not in obs.keys()
    before = {k: v.clone() for k, v in trainer.vec.pipeline.state_dict().items()}
    trainer.train(1)
    for k, v in trainer.vec.pipeline.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)
    if method == "vt_voltron":  # the attention pooling is part of the policy and trains
        keys = [k for k in trainer.alg.actor.state_dict() if k.startswith("branches.vis_feat.pool")]
        assert keys


def test_every_method_builds_and_runs_a_forward_pass():
    from rsl_rl.models import MLPModel

    from vtdexmanip.models.encoders import FeaturePipeline
    from vtdexmanip.rl.adapter import RslRlVecEnv
    from vtdexmanip.rl.policy import FusionModel
    from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
    from vtdexmanip.tasks.bottle_cap import BottleCapTask

    env = VTDexEnv(BottleCapTask(), EnvConfig(num_envs=2, nthread=1, camera="ego", image_size=32))
    raw = RslRlVecEnv(env).get_observations()
    pipelines = {}
    for name, method in METHODS.items():
        key = (method.vision, method.tactile == "t_mae")
        if key not in pipelines:
            pipelines[key] = FeaturePipeline(method, 32, random_weights=True)
        td = pipelines[key](raw).select(*method.obs_groups)
        groups = {"actor": list(method.obs_groups)}
        if name == "base":
            model = MLPModel(td, groups, "actor", 20, hidden_dims=(16,))
        else:
            model = FusionModel(td, groups, "actor", 20, hidden_dims=(16,),
                                tactile_encoder="linear" if method.tactile == "linear" else "mlp")
        with torch.inference_mode():
            out = model(td)
        assert out.shape == (2, 20) and torch.isfinite(out).all(), name


def test_latent_sizes_follow_the_benchmark():
    # facts section 4: 256 for one-encoder models, 384 for V+T-style models
    assert get_method("vt_joint_pretrain").feature_dim == 256
    assert get_method("v_pretrain_t_pretrain").feature_dim == 384
    assert get_method("v_clip").feature_dim == 256 and get_method("vt_clip").feature_dim == 384
    assert get_method("v_t").feature_dim == 384 and get_method("t").feature_dim == 256
