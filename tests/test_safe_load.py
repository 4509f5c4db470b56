"""Checkpoints and weight files are read without running code from them (vtdexmanip.safe_load).

Each loader gets a file whose pickle calls ``os.system("touch MARKER")`` when unpickled the unsafe
way, as a torch zip archive and as a plain pickle: the marker must not appear and the error must say
the file was refused as unsafe.
"""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from vtdexmanip.cli import main
from vtdexmanip.rl.train import RunConfig, load_checkpoint, train
from vtdexmanip.safe_load import UnreadableFileError, UnsafeFileError, from_plain, safe_torch_load, to_plain


class _Touch:
    """Unpickling this runs ``touch <marker>``."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _write_evil(path: Path, marker: Path, kind: str, extra: dict | None = None) -> Path:
    payload = {"format": "vtdexmanip-ppo-1", **(extra or {}), "model_state_dict": {"w": torch.zeros(2)},
               "hook": _Touch(marker)}
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "zip":
        torch.save(payload, path)
    else:
        path.write_bytes(pickle.dumps(payload, protocol=pickle.DEFAULT_PROTOCOL))
    return path


KINDS = ["zip", "plain"]


class _Plain:
    """An arbitrary class: not on the allow-list even though unpickling it runs nothing."""


@pytest.mark.parametrize("kind", KINDS)
def test_crafted_file_really_runs_code_when_loaded_unsafely(tmp_path, kind):
    # guards the other tests: the payload is live, so a loader without weights_only would create the marker
    marker = tmp_path / "ran"
    path = _write_evil(tmp_path / "evil.pt", marker, kind)
    if kind == "zip":
        torch.load(path, weights_only=False)
    else:
        pickle.loads(path.read_bytes())
    assert marker.exists()


@pytest.mark.parametrize("kind", KINDS)
def test_safe_torch_load_refuses_code_and_names_file(tmp_path, kind):
    marker = tmp_path / "ran"
    path = _write_evil(tmp_path / "evil.pt", marker, kind)
    with pytest.raises(UnsafeFileError, match=r"refused to load .*evil\.pt: .*outside the allow-list \(unsafe\)"):
        safe_torch_load(path)
    assert not marker.exists()


def test_safe_torch_load_refuses_unknown_classes(tmp_path):
    path = tmp_path / "obj.pt"
    torch.save({"x": _Plain()}, path)
    with pytest.raises(UnsafeFileError, match=r"unsafe.*_Plain"):
        safe_torch_load(path)


def test_truncated_and_junk_files_are_unreadable_not_unsafe(tmp_path):
    good = tmp_path / "good.pt"
    torch.save({"w": torch.arange(1000.0)}, good)
    data = good.read_bytes()
    cases = {"trunc.pt": data[: len(data) // 2], "junk.pt": b"not a checkpoint", "empty.pt": b"",
             "plain_trunc.pt": pickle.dumps({"a": list(range(100))})[:40]}
    for name, blob in cases.items():
        (tmp_path / name).write_bytes(blob)
        with pytest.raises(UnreadableFileError, match=rf"checkpoint .*{name} is unreadable") as err:
            safe_torch_load(tmp_path / name, what="checkpoint")
        assert not isinstance(err.value, UnsafeFileError)
    assert torch.equal(safe_torch_load(good)["w"], torch.arange(1000.0))


def test_numpy_state_round_trips_as_plain_tensors(tmp_path):
    state = {"qpos": np.random.default_rng(0).normal(size=(3, 4)), "ok": np.array([True, False]),
             "last": np.arange(6, dtype=np.float32).reshape(2, 3)[:, ::2], "n": np.int64(7), "x": np.float64(0.5),
             "names": np.array(["ab", "c"]), "empty": np.zeros((4, 0)), "u": np.arange(3, dtype=np.uint32),
             "rng": np.random.default_rng(1).bit_generator.state, "nested": [(np.float32(1.5), 2)]}
    path = tmp_path / "s.pt"
    torch.save(to_plain(state), path)
    assert torch.serialization.get_unsafe_globals_in_checkpoint(str(path)) == []
    back = from_plain(torch.load(path, weights_only=True))
    for key in ("qpos", "ok", "last", "names", "empty", "u"):
        assert back[key].dtype == state[key].dtype and back[key].shape == state[key].shape
        np.testing.assert_array_equal(back[key], state[key])
    assert type(back["n"]) is np.int64 and back["n"] == 7
    assert type(back["x"]) is np.float64 and back["x"] == 0.5
    assert back["rng"] == state["rng"]
    assert type(back["nested"][0][0]) is np.float32 and back["nested"][0][1] == 2


def test_numpy_checkpoints_of_earlier_versions_still_load(tmp_path):
    # PPO checkpoints written before numpy state was stored as tensors hold numpy arrays directly
    path = tmp_path / "old.pt"
    torch.save({"a": np.arange(5.0), "b": np.zeros((2, 0)), "c": np.float64(2.0), "d": np.array([True])}, path)
    out = safe_torch_load(path)
    np.testing.assert_array_equal(out["a"], np.arange(5.0))
    assert out["b"].shape == (2, 0) and out["c"] == 2.0 and out["d"].dtype == bool


# -- each loader ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A PPO run folder with config.json and no checkpoint (0 iterations)."""
    out = tmp_path_factory.mktemp("ppo") / "run"
    train(RunConfig(method="base", num_envs=2, iterations=0, nthread=1, out=str(out)), quiet=True)
    assert (out / "config.json").exists()
    return out


@pytest.mark.parametrize("kind", KINDS)
def test_ppo_checkpoint_refused_by_load_eval_and_resume(run_dir, tmp_path, kind, capsys):
    marker = tmp_path / "ran"
    latest = _write_evil(run_dir / "checkpoints" / "latest.pt", marker, kind,
                         {"task": "bottle_cap", "method": "base", "iteration": 1})
    try:
        with pytest.raises(UnsafeFileError, match="unsafe"):
            load_checkpoint(str(run_dir))
        assert main(["eval", str(run_dir), "--episodes", "1", "--json"]) == 2
        assert main(["eval", str(run_dir), "--episodes", "1", "--checkpoint", str(latest)]) == 2
        assert main(["train", "--resume", str(run_dir), "--iterations", "1", "--threads", "1", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err.count(f"refused to load {latest}") == 3 and "(unsafe)" in err
        assert not marker.exists()
    finally:
        latest.unlink()


@pytest.mark.parametrize("kind", KINDS)
def test_pretraining_checkpoint_refused(tmp_path, kind, capsys):
    marker = tmp_path / "ran"
    run = tmp_path / "pre"
    _write_evil(run / "checkpoints" / "latest.pt", marker, kind, {"train_format": "x"})
    assert main(["pretrain", "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert f"refused to load {run / 'checkpoints' / 'latest.pt'}" in err and "(unsafe)" in err
    assert not marker.exists()


@pytest.mark.parametrize("kind", KINDS)
def test_mae_weights_refused(tmp_path, kind):
    from vtdexmanip.models.vt_mae import load_mae

    marker = tmp_path / "ran"
    pt = _write_evil(tmp_path / "w" / "vt_mae.pt", marker, kind)
    with pytest.raises(UnsafeFileError, match=r"refused to load .*vt_mae\.pt.*unsafe"):
        load_mae(pt)
    # the original format (a .pt with its .json beside it) goes through the same loader
    (tmp_path / "w" / "vt_mae.json").write_text(json.dumps({"model_cfg": {}}))
    with pytest.raises(UnsafeFileError, match="unsafe"):
        load_mae(tmp_path / "w" / "vt_mae.json")
    assert not marker.exists()


@pytest.mark.parametrize("kind", KINDS)
def test_vision_weights_refused(tmp_path, kind):
    from vtdexmanip.models.vision import build_backbone

    marker = tmp_path / "ran"
    pt = _write_evil(tmp_path / "resnet18.pth", marker, kind)
    with pytest.raises(UnsafeFileError, match=r"refused to load .*resnet18\.pth.*unsafe"):
        build_backbone("resnet18", weights=pt)
    assert not marker.exists()


# -- TorchScript archives (OpenAI's CLIP file) ------------------------------------------------------------------
class _Scripted(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.visual = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.LayerNorm(4))
        self.scale = torch.nn.Parameter(torch.randn(5).half())
        self.register_buffer("resolution", torch.tensor(224))

    def forward(self, x):
        return self.visual(x) * self.scale[0]


def _scripted_archive(path: Path) -> dict:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module = torch.jit.trace(_Scripted(), torch.zeros(1, 3), check_trace=False)
        module.save(str(path))
        return dict(torch.jit.load(str(path)).state_dict())


def test_torchscript_tensors_are_read_without_jit_load(tmp_path):
    from vtdexmanip.safe_load import read_torchscript_state_dict

    path = tmp_path / "ts.pt"
    want = _scripted_archive(path)
    got = read_torchscript_state_dict(path)
    assert list(got) == list(want)
    for key in want:
        assert got[key].dtype == want[key].dtype and torch.equal(got[key], want[key]), key


def test_torchscript_archive_with_code_in_its_pickle_is_refused(tmp_path):
    import zipfile

    from torch import nn

    from vtdexmanip.models.vision import BACKBONES

    src, evil, marker = tmp_path / "ts.pt", tmp_path / "ViT-B-16.pt", tmp_path / "ran"
    _scripted_archive(src)
    payload = pickle.dumps(_Touch(marker), protocol=2)
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(evil, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            zout.writestr(item, payload if item.filename.endswith("/data.pkl") else data)
    with pytest.raises(UnsafeFileError, match=r"refused to load .*ViT-B-16\.pt.*unsafe.*system"):
        BACKBONES["clip"].read_state_dict(evil, nn.Identity())
    assert not marker.exists()
    with zipfile.ZipFile(evil) as z:  # the payload is live: plain unpickling runs it
        pickle.loads(z.read(next(n for n in z.namelist() if n.endswith("/data.pkl"))))
    assert marker.exists()
