"""lerobot's own `PI05Policy` on this machine, its unreachable parts stubbed at the narrowest seams.

lerobot 0.4.4's smallest π0.5 (`paligemma_variant` and `action_expert_variant` both `gemma_300m`) builds here
(40-108 s, 7.5 GiB peak) and then refuses to run: `PI05Pytorch` checks for lerobot's own transformers fork
(`transformers.models.siglip.check`, not on PyPI), and past the check its layers call the fork's adaRMS norm
(`input_layernorm(h, cond=...)`, `modeling_gemma._gated_residual`), which stock transformers lacks. So only
`PaliGemmaWithExpertModel` (SigLIP + PaliGemma + the Gemma action expert) is replaced, by a small module with
its interface (`embed_image`, `embed_language_tokens`, `forward` over [prefix, suffix] embeddings), which
records what it receives; the fork check is answered for it. Everything else is lerobot's: `PI05Policy`,
`PI05Pytorch` (prefix/suffix embedding, attention masks, the flow-matching sampler, the action projections),
`save_pretrained` / `from_pretrained`, and the processor pipelines of `make_pi05_pre_post_processors`
(rename, batch, quantile normalization, state discretization into the prompt, tokenization, unnormalization),
saved as a checkpoint folder and loaded back by `Pi05Runner.load`. The PaliGemma tokenizer cannot be
downloaded: a word-level tokenizer over the prompt's words, built offline with `tokenizers`, answers for it.
"""

from __future__ import annotations

import sys
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

PALIGEMMA_TOKENIZER = "google/paligemma-3b-pt-224"
#: the dataset's camera names -> pi05_base's, as `lerobot-train --rename_map` maps them (docs/lerobot.md)
RENAME = {
    "observation.images.shoulder": "observation.images.base_0_rgb",
    "observation.images.wrist": "observation.images.left_wrist_0_rgb",
}
IMAGE_TOKENS = 4  # per camera (SigLIP gives 256 at 224 px)


def offline_tokenizer(folder: Path) -> Any:
    """A fast tokenizer for lerobot's π0.5 prompt ("Task: pick, State: 12 200 …;\\nAction: ")."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    words = ["<pad>", "<unk>", "Task", "State", "Action", ":", ",", ";", "pick", "place", "drop", "reset"]
    words += [str(i) for i in range(256)]
    tok = Tokenizer(models.WordLevel({w: i for i, w in enumerate(words)}, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", unk_token="<unk>")
    fast.save_pretrained(folder)
    return fast


def make_stub(records: list[dict[str, Any]]) -> type:
    import torch
    from torch import nn

    class PaliGemmaWithExpertStub(nn.Module):
        """`PaliGemmaWithExpertModel`'s interface; the suffix output is zero, so each denoising step's
        velocity is the action projection's bias."""

        def __init__(self, vlm_config: Any, action_expert_config: Any, **_: Any) -> None:
            super().__init__()
            width = action_expert_config.width
            self.patch = nn.Linear(3, vlm_config.width)
            self.tokens = nn.Embedding(512, vlm_config.width)
            conf = types.SimpleNamespace(_attn_implementation="sdpa")
            self.paligemma = types.SimpleNamespace(language_model=types.SimpleNamespace(config=conf))
            self.gemma_expert = types.SimpleNamespace(model=types.SimpleNamespace(config=conf))
            self.width = width
            self.records = records

        def embed_image(self, img: torch.Tensor) -> torch.Tensor:
            self.records.append({"image": img.detach().clone()})
            pooled = torch.nn.functional.adaptive_avg_pool2d(img, (2, 2)).flatten(2).transpose(1, 2)
            return self.patch(pooled)  # [B, IMAGE_TOKENS, width]

        def embed_language_tokens(self, tokens: torch.Tensor) -> torch.Tensor:
            self.records.append({"tokens": tokens.detach().clone()})
            return self.tokens(tokens)

        def forward(
            self,
            attention_mask: torch.Tensor,
            position_ids: torch.Tensor,
            past_key_values: Any,
            inputs_embeds: list[torch.Tensor | None],
            use_cache: bool,
            adarms_cond: list[torch.Tensor | None] | None = None,
        ) -> tuple[list[torch.Tensor | None], Any]:
            prefix, suffix = inputs_embeds
            if suffix is None:  # the prefix pass: its cache
                self.records.append({"prefix": tuple(prefix.shape), "mask": tuple(attention_mask.shape)})
                return [prefix, None], {"prefix": prefix}
            assert past_key_values is not None and adarms_cond is not None and adarms_cond[1] is not None
            return [None, torch.zeros(*suffix.shape[:2], self.width)], None

    return PaliGemmaWithExpertStub


def stats(n: int, low: float, high: float) -> dict[str, Any]:
    import torch

    lo, hi = np.full(n, low, np.float32), np.full(n, high, np.float32)
    mid = (lo + hi) / 2
    out = {"min": lo, "max": hi, "mean": mid, "std": (hi - lo) / 4, "q01": lo, "q99": hi}
    return {k: torch.from_numpy(v) for k, v in out.items()}


@pytest.fixture(scope="session")
def lerobot_pi05() -> Any:
    """lerobot's pi05 modules (skips where lerobot is not installed)."""
    from occ4m.eval import lerobot_compat

    try:
        lerobot_compat.import_lerobot()
    except lerobot_compat.LerobotMissing as exc:
        pytest.skip(str(exc))
    from lerobot.policies.pi05 import modeling_pi05, processor_pi05

    return types.SimpleNamespace(modeling=modeling_pi05, processor=processor_pi05)


@pytest.fixture
def pi05_stubbed(lerobot_pi05: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Any]:
    """`make(action_target, action_halfwidth)`: a π0.5 checkpoint folder with the dataset's features, made
    by lerobot's own classes (see the module docstring); `records`: what the stubbed VLM received."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.pi05 import PI05Config
    from lerobot.processor import tokenizer_processor

    from occ4m.executor import pi05

    records: list[dict[str, Any]] = []
    tok_dir = tmp_path / "tokenizer"
    offline_tokenizer(tok_dir)
    check = types.ModuleType("transformers.models.siglip.check")
    check.check_whether_transformers_replace_is_installed_correctly = lambda: True  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "transformers.models.siglip.check", check)
    monkeypatch.setattr(lerobot_pi05.modeling, "PaliGemmaWithExpertModel", make_stub(records))
    real = tokenizer_processor.AutoTokenizer.from_pretrained

    def from_pretrained(name: str, *args: Any, **kwargs: Any) -> Any:
        return real(str(tok_dir) if name == PALIGEMMA_TOKENIZER else name, *args, **kwargs)

    monkeypatch.setattr(tokenizer_processor.AutoTokenizer, "from_pretrained", from_pretrained)

    def make(action_low: np.ndarray, action_high: np.ndarray) -> Path:
        visual = PolicyFeature(FeatureType.VISUAL, (3, 224, 224))
        config = PI05Config(
            paligemma_variant="gemma_300m",
            action_expert_variant="gemma_300m",
            device="cpu",
            num_inference_steps=4,
            input_features={
                "observation.images.base_0_rgb": visual,
                "observation.images.left_wrist_0_rgb": visual,
                "observation.images.right_wrist_0_rgb": visual,
                pi05.STATE_KEY: PolicyFeature(FeatureType.STATE, (pi05.STATE_DIM,)),
            },
            output_features={pi05.ACTION_KEY: PolicyFeature(FeatureType.ACTION, (pi05.ACTION_DIM,))},
        )
        policy = lerobot_pi05.modeling.PI05Policy(config)
        import torch

        with torch.no_grad():  # velocity = the bias = 0: the sampled chunk is the noise, in [-1, 1] units
            policy.model.action_out_proj.bias.zero_()
            policy.model.action_out_proj.weight.zero_()
        dataset_stats = {
            pi05.STATE_KEY: stats(pi05.STATE_DIM, -3.0, 3.0),
            pi05.ACTION_KEY: {
                **stats(pi05.ACTION_DIM, 0, 1),
                "q01": torch.tensor(action_low, dtype=torch.float32),
                "q99": torch.tensor(action_high, dtype=torch.float32),
            },
        }
        pre, post = lerobot_pi05.processor.make_pi05_pre_post_processors(config, dataset_stats)
        pre.steps[0].rename_map = dict(RENAME)  # as lerobot-train's --rename_map override sets it
        out = tmp_path / "pretrained_model"
        policy.save_pretrained(out)
        pre.save_pretrained(out)
        post.save_pretrained(out)
        records.clear()
        return out

    yield types.SimpleNamespace(make=make, records=records, tokenizer_dir=tok_dir)
