"""The π0.5 adapter against lerobot's own `PI05Policy` and processors (conftest: the VLM stubbed, the rest
lerobot's), and the checkpoint folder checks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from occ4m.executor import pi05
from occ4m.executor.render import YELLOW
from occ4m.schemas import RobotCommand

pytestmark = pytest.mark.slow

TARGET = np.array([0.1, -0.2, 0.3, 0.0, 0.5, 0.0, -2.0, 0.0, 2.5, 0.8, 3.0])  # gripper beyond +1: clipped


def images() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    return rng.integers(0, 60, (120, 160, 3), dtype=np.uint8), rng.integers(0, 255, (120, 160, 3), np.uint8)


def test_pi05_policy_takes_the_adapter_batch_through_its_checkpoint_processors_and_its_chunk_maps_to_commands(
    pi05_stubbed,
):
    import torch
    from lerobot.policies.pi05.modeling_pi05 import resize_with_pad_torch

    checkpoint = pi05_stubbed.make(TARGET - 1e-4, TARGET + 1e-4)
    runner = pi05.Pi05Runner.load(checkpoint, device="cpu")
    assert type(runner.policy).__name__ == "PI05Policy"
    shoulder, wrist = images()
    qpos = np.linspace(-1.2, 1.2, 12)
    batch = pi05.observation_batch(shoulder, wrist, qpos, "pick", (80.0, 60.0))
    processed: list[dict] = []
    real = runner.preprocess
    runner.preprocess = lambda b: processed.append(real(b)) or processed[-1]
    chunk = runner.predict(batch)

    # what lerobot's preprocessor handed the policy: the dataset's cameras renamed to pi05_base's
    keys = set(processed[0])
    assert {"observation.images.base_0_rgb", "observation.images.left_wrist_0_rgb"} <= keys
    assert pi05.SHOULDER_KEY not in keys and pi05.WRIST_KEY not in keys
    # what the class's VLM received: both cameras resized with padding to 224 in [-1, 1], the third padded
    seen = [r["image"] for r in pi05_stubbed.records if "image" in r]
    assert len(seen) == 3 and all(tuple(s.shape) == (1, 3, 224, 224) for s in seen)
    for got, key in zip(seen, (pi05.SHOULDER_KEY, pi05.WRIST_KEY), strict=False):
        hwc = torch.from_numpy(batch[key]).permute(0, 2, 3, 1)
        want = resize_with_pad_torch(hwc, 224, 224).permute(0, 3, 1, 2) * 2 - 1
        assert torch.allclose(got, want, atol=1e-5)
    assert torch.all(seen[2] == -1)
    ring = ((seen[0][0].permute(1, 2, 0).numpy() + 1) / 2 * 255).round()
    assert (np.abs(ring - YELLOW).sum(axis=2) < 60).sum() > 10  # the cue ring reached the policy
    # the prompt: the skill word and the state, quantile-normalized and discretized into 256 bins
    tokens = next(r["tokens"] for r in pi05_stubbed.records if "tokens" in r)
    words = pi05_stubbed_decode(pi05_stubbed.tokenizer_dir, tokens)
    assert words[:6] == ["Task", ":", "pick", ",", "State", ":"]
    bins = np.digitize(qpos / 3.0, np.linspace(-1, 1, 257)[:-1]) - 1
    assert [int(w) for w in words[6:18]] == bins.tolist()

    # one chunk out, unnormalized by the checkpoint's postprocessor, mapped to commands
    assert chunk.shape == (50, pi05.ACTION_DIM)
    assert chunk == pytest.approx(np.broadcast_to(TARGET, chunk.shape), abs=2e-3)
    rows = pi05.sim_actions(chunk, steps=pi05.chunk_steps(0.05))
    assert rows.shape == (16, 11) and np.all(rows[:, 10] == 1.0)
    for i, row in enumerate(rows):
        cmd = RobotCommand(
            seq=i,
            state_seq=0,
            state_t=0.0,
            arm=row[3:10].tolist(),
            gripper=float(row[10]),
            base=row[:3].tolist(),
        )
        assert cmd.arm == pytest.approx(TARGET[3:10], abs=2e-3)


def pi05_stubbed_decode(folder: Path, tokens) -> list[str]:
    from transformers import AutoTokenizer

    tok = AutoTokenizer.from_pretrained(str(folder))
    ids = [int(t) for t in tokens[0] if int(t) != tok.pad_token_id]
    return tok.convert_ids_to_tokens(ids)


def test_a_checkpoint_whose_action_is_not_the_datasets_is_refused(pi05_stubbed):
    checkpoint = pi05_stubbed.make(TARGET - 1, TARGET + 1)
    config = json.loads((checkpoint / "config.json").read_text())
    config["output_features"]["action"]["shape"] = [8]
    (checkpoint / "config.json").write_text(json.dumps(config))
    with pytest.raises(pi05.CheckpointError, match="action is \\[8\\], not the 11"):
        pi05.Pi05Runner.load(checkpoint, device="cpu")


PI05 = '{"type": "pi05"}'
HUB_BASE = '{"base_model_name_or_path": "lerobot/pi05_base"}'  # a hub id: fetched by from_pretrained
ADAPTER = {"adapter_model.safetensors": ""}


@pytest.mark.parametrize(
    ("files", "message"),
    [
        (None, "no such checkpoint folder"),
        ({}, "config.json: not a lerobot policy config"),
        ({"config.json": '{"type": "act"}'}, "policy type 'act', not 'pi05'"),
        ({"config.json": '{"type": "pi05"}'}, "no model.safetensors"),
        ({"config.json": '{"type": "pi05"}', "model.safetensors": ""}, "no policy_preprocessor.json"),
        ({"config.json": PI05, "adapter_config.json": "[1]"}, "not a peft adapter config"),
        ({"config.json": PI05, "adapter_config.json": "{}"}, "no base_model_name_or_path"),
        ({"config.json": PI05, "adapter_config.json": HUB_BASE}, "without its adapter_model.safetensors"),
        (
            {
                "config.json": PI05,
                "adapter_config.json": '{"base_model_name_or_path": "/no/base"}',
                **ADAPTER,
            },
            "its base policy '/no/base' is not a checkpoint folder",
        ),
        ({"config.json": PI05, "adapter_config.json": HUB_BASE, **ADAPTER}, "no policy_preprocessor.json"),
    ],
)
def test_checkpoint_folders_are_checked_before_lerobot_is_imported(tmp_path, files, message):
    folder = tmp_path / "ckpt"
    if files is not None:
        folder.mkdir()
        for name, text in files.items():
            (folder / name).write_text(text)
    with pytest.raises(pi05.CheckpointError, match=message):
        pi05.check_checkpoint(folder)


#: the LoRA checkpoint is made with lerobot's π0.5 default targets (`PI05Policy._get_default_peft_targets`, as
#: docs/lerobot.md's `--peft.method_type=LORA --peft.r=16` gets them): the action expert's q/v projections,
#: absent here (the expert is the stubbed VLM's part), and `model.action_in_proj|action_out_proj|…`, which
#: exist; `model.action_out_proj` is the one that decides the chunk here
LORA_RANK = 4


def test_a_lora_checkpoint_made_as_lerobot_train_makes_it_loads_on_its_base_and_its_adapter_moves_the_chunk(
    pi05_stubbed, lerobot_pi05, tmp_path, monkeypatch
):
    import dataclasses

    import torch
    from lerobot.configs.default import DatasetConfig, PeftConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.train_utils import save_checkpoint

    stub = lerobot_pi05.modeling.PaliGemmaWithExpertModel

    class ConstantExpert(stub):  # type: ignore[misc, valid-type]
        """The conftest stub with a suffix output of ones instead of zeros, so `action_out_proj`'s input is
        a known vector and a LoRA delta B·A on it reaches the velocity (zeros would hide any adapter)."""

        def forward(self, *args, **kwargs):
            out, cache = super().forward(*args, **kwargs)
            return ([None, torch.ones_like(out[1])] if out[1] is not None else out), cache

    monkeypatch.setattr(lerobot_pi05.modeling, "PaliGemmaWithExpertModel", ConstantExpert)
    base = pi05_stubbed.make(TARGET - 1e-4, TARGET + 1e-4)  # base velocity 0: its chunk is TARGET

    # lerobot_train.train: the policy from --policy.path, wrapped by --peft.*, saved by save_checkpoint
    policy = lerobot_pi05.modeling.PI05Policy.from_pretrained(str(base))
    policy.config.pretrained_path = base
    peft = PeftConfig(method_type="LORA", r=LORA_RANK)
    lora = policy.wrap_with_peft(peft_cli_overrides=dataclasses.asdict(peft))
    adapted = {
        name.split(".lora_A.")[0].rsplit(".", 1)[1]
        for name, _ in lora.named_parameters()
        if ".lora_A." in name
    }
    assert adapted == {"action_in_proj", "action_out_proj"}
    out_proj = lora.base_model.model.model.action_out_proj
    # "trained" adapter: A·1 = 1 per rank, so velocity = scaling · B.sum(1) = the shift d · 1e4 (action units
    # of the ±1e-4 quantile window per normalized unit), and the 4 Euler steps from t=1 to 0 subtract it
    shift = np.linspace(0.1, 1.1, pi05.ACTION_DIM)
    rows = np.zeros((out_proj.out_features, LORA_RANK))
    rows[: pi05.ACTION_DIM] = (shift * 1e4 / LORA_RANK / out_proj.scaling["default"])[:, None]
    with torch.no_grad():
        out_proj.lora_A["default"].weight.fill_(1.0 / out_proj.in_features)
        out_proj.lora_B["default"].weight.copy_(torch.from_numpy(rows))
    pre, post = make_pre_post_processors(policy.config, str(base))
    cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id="local/occ4m_demos"), policy=policy.config, peft=peft
    )
    save_checkpoint(tmp_path / "lora" / "last", 1, cfg, lora, None, None, pre, post)
    adapter = tmp_path / "lora" / "last" / "pretrained_model"
    assert (adapter / "adapter_config.json").is_file() and not (adapter / "model.safetensors").exists()
    assert json.loads((adapter / "adapter_config.json").read_text())["base_model_name_or_path"] == str(base)

    runner = pi05.Pi05Runner.load(adapter, device="cpu")
    assert type(runner.policy).__name__ == "PeftModel"
    shoulder, wrist = images()
    batch = pi05.observation_batch(shoulder, wrist, np.linspace(-1.2, 1.2, 12), "place", (80.0, 60.0))
    chunk = runner.predict(batch)
    assert chunk.shape == (50, pi05.ACTION_DIM)
    assert chunk == pytest.approx(np.broadcast_to(TARGET - shift, chunk.shape), abs=2e-3)
    assert pi05.Pi05Runner.load(base, device="cpu").predict(batch) == pytest.approx(
        np.broadcast_to(TARGET, chunk.shape), abs=2e-3
    )
