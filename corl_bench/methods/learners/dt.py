"""The ``dt`` learner: L2M's multi-domain Decision Transformer with tokenized actions.

Facts taken from L2M (Schmied et al., NeurIPS 2023; ml-jku/L2M: ``DiscreteDTModel``,
``MultiDomainDiscreteDTModel``, ``MultiPromptDTModel``, ``OnlineDecisionTransformerModel``
and ``DiscreteDecisionTransformerSb3``); the code is written for this harness, without the
transformers library:

- a GPT-2 causal transformer (pre-LayerNorm blocks, GELU MLP of width 4h, dropout
  0.1 on embeddings, attention weights and residuals, final LayerNorm; GPT-2 init:
  N(0, 0.02) weights, output projections N(0, 0.02 / sqrt(2 * layers))).
- tokens per timestep ``[s, R, a_1 ... a_k, r]``: a linear state embedding (states are
  zero-padded to a fixed width by the alignment), a linear return-to-go embedding (RTG /
  ``return_scale``), one token per action dimension (an ``nn.Embedding`` over 64 bins plus
  a pad token with a zero, untrained row: ``padding_idx``), a linear reward embedding. As in
  L2M, an action dimension the task lacks (zero-padded by the alignment) gets the token of
  0.0 (L2M's buffer pads actions with 0.0 before tokenizing) and only padded (left) steps
  get the pad token (``actions[attention_mask == 0] = pad``). ``a_pos_embds`` (L2M's
  option, off by default there and here) adds a learned embedding per action dimension to
  the action tokens. A learned timestep embedding (``max_episode_length`` rows) is added to
  every token of a step; the stacked tokens go through ``embed_ln``. GPT-2's ``wpe`` is only
  ever read at position 0 in L2M (``global_pos_embds=False``), i.e. one learned vector added
  to every token: kept here as ``position_bias``.
- action dimension j is predicted from the token before it (R predicts a_1, a_1 predicts
  a_2, ...): a linear head to 64 logits, cross-entropy averaged over the real action
  tokens; padded dimensions and padded (left) steps get no loss.
- inference is autoregressive over the action dimensions only (one prediction per dimension,
  argmax each time, batched over envs), as ``DiscreteDecisionTransformerSb3.get_action_pred``;
  L2M runs the whole context through the model for each dimension, here the context goes
  through once and each dimension adds its new tokens to the cached keys and values (the
  same logits to float rounding: attention is causal).

Modulation hook (for the ``modulation_pool`` strategy): the attention Q and V projections
and the MLP up-projection are :class:`LoRALinear` wrappers of plain ``nn.Linear`` layers.
A strategy adds a pool of P adapters (``add_adapters``) and attaches a *selector* module
(``attach_selector``); every ``loss``/``predict_segment`` then asks the selector for one
adapter per sample from the query (``query_embedding``) and the LoRA layers add
``scaling * B_i(A_i(.))`` for each sample's adapter ``i`` (batched: only the adapters in use
are stacked and gathered per sample, so unused adapters get no gradient at all).

Query: L2M's ``embed_key: mean`` + ``agg_token: s`` reads the *input* embeddings of the
transformer (``compute_learnable_prompt_inputs`` passes ``stacked_inputs``), i.e. the state
tokens after the timestep embedding and ``embed_ln``, before any transformer block; the
query is their masked mean over the context. Same here.

Deviations from L2M's code (each for a reason):

- The MLP LoRA follows L2M's code, not the usual LoRA: L2M adds ``(c_fc(x) @ A @ B)``,
  computed from the up-projection's *output* (4h -> r -> 4h), to that output before the
  GELU. That is ``ff_source="output"`` (the default); ``"input"`` gives standard LoRA on
  the up-projection (h -> r -> 4h).
- LoRA A is Kaiming-uniform (a = sqrt 5) per matrix (fan-in = the matrix's input width),
  as LoRA/PEFT do; L2M calls ``kaiming_uniform_`` on its whole 5-D pool tensor, whose
  fan-in spans layers and matrices (about 30x smaller bounds at 6x768). B is zero in both,
  so the model starts unchanged either way.
- The predicted token is embedded directly at the next autoregressive step; L2M writes
  the decoded value back and re-tokenizes it (identical for its 64 bins on [-1, 1], where
  the lower edge encodes back to its own token).
- Rewards share ``return_scale`` with the RTG (the reward token sees reward / scale), so
  the two scalar tokens are in the same units.
- Timesteps past ``max_episode_length - 1`` are clamped (L2M's embedding would fail).
- Evaluation segments carry no action mask (the harness is task-agnostic): the action
  dimensions treated as real are the segment's ``action_mask`` when given, else those the
  selected adapter saw in training (the selector's ``action_dims``), else all of them.

Return-to-go at evaluation: the harness gives ``returns_to_go`` when it knows the task's
target (L2M's rule, ``min(previous - reward, target)``); without a task id it gives only
``returns_received`` (the episode's return before each step), and the target comes with the
matched modulator (the selector's ``target_return``: the target of the task that trained
it), as L2M's evaluation conditions each environment on its own target; a modulator that
never trained falls back to the highest configured target.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from corl_bench.methods.learners.base import Learner
from corl_bench.methods.registry import register_learner
from corl_bench.methods.tokenizer import DECODINGS, ActionTokenizer

DEFAULTS: dict = {
    "layers": 6,
    "heads": 12,
    "hidden": 768,
    "context": 5,
    "max_episode_length": 1000,
    "dropout": 0.1,
    "activation": "gelu",  # L2M: huggingface activation_function gelu (ACTIVATIONS)
    "bins": 64,
    "decode": "lower",
    "action_selection": "argmax",  # L2M's default (deterministic); see ACTION_SELECTIONS
    "return_scale": 1.0,
    "target_return": 1.0,
    "a_pos_embds": False,  # L2M DiscreteDTModel(a_pos_embds=False): one embedding per action dim
    "lr": 1e-4,
    "weight_decay": 1e-2,
    "grad_clip": 0.25,
    "batch_size": 256,
}

FF_SOURCES = ("output", "input")
# how an action token is chosen from its logits at evaluation: "argmax" is L2M's default
# (``DiscreteDTModel.get_action_from_logits``); "sample" draws it from the categorical, as
# L2M's ``stochastic_policy`` does; "mean" (corl-bench) acts with the expected value of the
# bins' centres and feeds that value's token to the next autoregressive step
ACTION_SELECTIONS = ("argmax", "sample", "mean")
INIT_STD = 0.02  # GPT-2 / HF DecisionTransformer initializer_range


# --------------------------------------------------------------------------------------
# LoRA
# --------------------------------------------------------------------------------------
class LoRALinear(nn.Module):
    """``base(x) + scaling * B_i(A_i(src))`` with ``i`` the active adapter of each sample.

    ``src`` is the layer input (``source="input"``, standard LoRA) or the base layer's
    output (``source="output"``, L2M's feed-forward modulation). With no adapters or no
    selection the layer is exactly ``base``."""

    def __init__(self, base: nn.Linear, source: str = "input"):
        super().__init__()
        if source not in FF_SOURCES:
            raise ValueError(f"LoRA source must be one of {FF_SOURCES}, not {source!r}")
        self.base = base
        self.source = source
        self.lora_A = nn.ParameterList()
        self.lora_B = nn.ParameterList()
        self.rank = 0
        self.scaling = 0.0
        self._ids: list[int] | None = None
        self._inverse: torch.Tensor | None = None

    @property
    def in_features(self) -> int:
        return self.base.in_features

    @property
    def out_features(self) -> int:
        return self.base.out_features

    @property
    def num_adapters(self) -> int:
        return len(self.lora_A)

    def add_adapters(self, count: int, rank: int, alpha: float, source: str | None = None) -> None:
        """Append ``count`` adapters: A (rank, src width) Kaiming-uniform, B (out, rank) zero.
        Drawn from the CPU generator, so seeding it makes the pool reproducible."""
        if self.num_adapters:
            raise RuntimeError("this LoRA layer already has adapters")
        if source is not None:
            if source not in FF_SOURCES:
                raise ValueError(f"LoRA source must be one of {FF_SOURCES}, not {source!r}")
            self.source = source
        width = self.in_features if self.source == "input" else self.out_features
        weight = self.base.weight
        for _ in range(int(count)):
            a = torch.empty(int(rank), width)
            nn.init.kaiming_uniform_(a, a=math.sqrt(5))
            b = torch.zeros(self.out_features, int(rank))
            self.lora_A.append(nn.Parameter(a.to(device=weight.device, dtype=weight.dtype)))
            self.lora_B.append(nn.Parameter(b.to(device=weight.device, dtype=weight.dtype)))
        self.rank = int(rank)
        self.scaling = float(alpha) / float(rank)

    def set_selection(self, ids: list[int] | None, inverse: torch.Tensor | None) -> None:
        """``ids``: the adapters in use (sorted); ``inverse``: (N,) position of each
        sample's adapter in ``ids``. ``None`` switches the adapters off."""
        self._ids, self._inverse = ids, inverse

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.base(x)
        if self._ids is None or not self.num_adapters:
            return y
        src = x if self.source == "input" else y
        ids = self._ids
        if len(ids) == 1:  # one adapter for the whole batch: plain matmuls
            delta = F.linear(F.linear(src, self.lora_A[ids[0]]), self.lora_B[ids[0]])
        else:
            if src.shape[0] != self._inverse.shape[0]:
                raise ValueError(
                    f"adapter selection for {self._inverse.shape[0]} samples, "
                    f"input has {src.shape[0]}"
                )
            # stack only the adapters in use, then gather one per sample
            a = torch.stack([self.lora_A[i] for i in ids])[self._inverse]  # (N, r, src)
            b = torch.stack([self.lora_B[i] for i in ids])[self._inverse]  # (N, out, r)
            z = torch.einsum("n...i,nri->n...r", src, a)
            delta = torch.einsum("n...r,nor->n...o", z, b)
        return y + self.scaling * delta


# --------------------------------------------------------------------------------------
# the GPT-2 backbone
# --------------------------------------------------------------------------------------
class CausalSelfAttention(nn.Module):
    def __init__(self, hidden: int, heads: int, dropout: float):
        super().__init__()
        self.heads = heads
        self.q = LoRALinear(nn.Linear(hidden, hidden))
        self.k = nn.Linear(hidden, hidden)
        self.v = LoRALinear(nn.Linear(hidden, hidden))
        self.proj = nn.Linear(hidden, hidden)
        self.attn_dropout = float(dropout)
        self.resid_dropout = nn.Dropout(dropout)

    def forward(
        self, x: torch.Tensor, allowed: torch.Tensor, cache: dict | None = None
    ) -> torch.Tensor:
        """``allowed``: (B, 1, queries, keys). With a ``cache`` (a dict, empty at first), the
        tokens of ``x`` come after those whose keys and values it holds, and it is extended
        with theirs: incremental decoding, the same attention as over the whole sequence."""
        batch, length, hidden = x.shape

        def split(t):
            return t.view(batch, length, self.heads, hidden // self.heads).transpose(1, 2)

        q, k, v = split(self.q(x)), split(self.k(x)), split(self.v(x))
        if cache is not None:
            if cache:
                k, v = torch.cat([cache["k"], k], dim=2), torch.cat([cache["v"], v], dim=2)
            cache["k"], cache["v"] = k, v
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=allowed, dropout_p=self.attn_dropout if self.training else 0.0
        )
        out = out.transpose(1, 2).reshape(batch, length, hidden)
        return self.resid_dropout(self.proj(out))


# the MLP's activation: L2M's configs set the transformers GPT-2's ``activation_function:
# gelu`` (cdt_pretrain_disc.yaml, cdt_mpdt_disc.yaml), the exact erf GELU, where GPT-2's own
# default is ``gelu_new``, the tanh approximation (what this learner used before it read them)
ACTIVATIONS = {"gelu": "none", "gelu_new": "tanh"}


class MLP(nn.Module):
    def __init__(self, hidden: int, dropout: float, activation: str = "gelu"):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(
                f"dt activation must be one of {tuple(ACTIVATIONS)}, not {activation!r}"
            )
        self.up = LoRALinear(nn.Linear(hidden, 4 * hidden), source="output")
        self.act = nn.GELU(approximate=ACTIVATIONS[activation])
        self.down = nn.Linear(4 * hidden, hidden)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout(self.down(self.act(self.up(x))))


class Block(nn.Module):
    """GPT-2 block: x + attn(ln_1(x)), then x + mlp(ln_2(x))."""

    def __init__(self, hidden: int, heads: int, dropout: float, activation: str = "gelu"):
        super().__init__()
        self.ln_1 = nn.LayerNorm(hidden)
        self.attn = CausalSelfAttention(hidden, heads, dropout)
        self.ln_2 = nn.LayerNorm(hidden)
        self.mlp = MLP(hidden, dropout, activation)

    def forward(
        self, x: torch.Tensor, allowed: torch.Tensor, cache: dict | None = None
    ) -> torch.Tensor:
        x = x + self.attn(self.ln_1(x), allowed, cache)
        return x + self.mlp(self.ln_2(x))


def _largest_divisor_at_most(width: int, limit: int) -> int:
    for heads in range(max(1, min(limit, width)), 0, -1):
        if width % heads == 0:
            return heads
    return 1


# --------------------------------------------------------------------------------------
# the learner
# --------------------------------------------------------------------------------------
@register_learner("dt")
class DecisionTransformerLearner(Learner):
    batch_kind = "segments"
    choices = {
        "activation": tuple(ACTIVATIONS),
        "action_selection": ACTION_SELECTIONS,
        "decode": DECODINGS,
    }
    evaluation_only = ("target_return", "action_selection")
    # acting decodes each action dimension from cached keys and values (``_cached_logits``)
    # instead of the whole context again per dimension: the same logits to float rounding,
    # 1 + act_dim tokens through the blocks per step instead of act_dim x the context's;
    # False restores the full recomputation (``benchmarks/scripts/speed_ab.py dt``)
    cache_keys = True

    def __init__(self, obs_dim: int, act_dim: int, num_tasks: int, config: dict):
        super().__init__()
        cfg = {**DEFAULTS, **(config or {})}
        hidden, heads, layers = int(cfg["hidden"]), int(cfg["heads"]), int(cfg["layers"])
        if hidden % heads:
            raise ValueError(f"dt hidden width {hidden} is not divisible by {heads} heads")
        self.config = cfg
        self.obs_dim, self.act_dim, self.num_tasks = int(obs_dim), int(act_dim), int(num_tasks)
        self.hidden, self.heads, self.layers = hidden, heads, layers
        self.context = int(cfg["context"])
        self.max_episode_length = int(cfg["max_episode_length"])
        self.return_scale = float(cfg["return_scale"])
        self.tokenizer = ActionTokenizer(int(cfg["bins"]), -1.0, 1.0, decode=str(cfg["decode"]))
        self.set_action_selection(cfg["action_selection"])
        self.tokens_per_step = self.act_dim + 3  # s, R, a_1..a_k, r
        dropout = float(cfg["dropout"])

        self.embed_state = nn.Linear(self.obs_dim, hidden)
        self.embed_return = nn.Linear(1, hidden)
        self.embed_reward = nn.Linear(1, hidden)
        self.embed_action = nn.Embedding(
            self.tokenizer.vocab_size, hidden, padding_idx=self.tokenizer.pad_token
        )
        self.a_pos_embds = bool(cfg["a_pos_embds"])
        if self.a_pos_embds:  # L2M's embed_act_pos: one learned vector per action dimension
            self.embed_action_position = nn.Embedding(self.act_dim, hidden)
        self.embed_timestep = nn.Embedding(self.max_episode_length, hidden)
        self.embed_ln = nn.LayerNorm(hidden)
        self.position_bias = nn.Parameter(torch.zeros(hidden))  # GPT-2 wpe[0]
        self.drop = nn.Dropout(dropout)
        activation = str(cfg["activation"])
        self.blocks = nn.ModuleList(
            [Block(hidden, heads, dropout, activation) for _ in range(layers)]
        )
        self.ln_f = nn.LayerNorm(hidden)
        self.action_head = nn.Linear(hidden, self.tokenizer.bins)
        self._init_weights()
        self.register_module("selector", None)

    def _init_weights(self) -> None:
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.normal_(module.weight, 0.0, INIT_STD)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
            elif isinstance(module, nn.Embedding):
                nn.init.normal_(module.weight, 0.0, INIT_STD)
                if module.padding_idx is not None:
                    with torch.no_grad():
                        module.weight[module.padding_idx].zero_()
            elif isinstance(module, nn.LayerNorm):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)
        nn.init.normal_(self.position_bias, 0.0, INIT_STD)
        for block in self.blocks:  # GPT-2: residual projections scaled by 1/sqrt(2 * layers)
            for proj in (block.attn.proj, block.mlp.down):
                nn.init.normal_(proj.weight, 0.0, INIT_STD / math.sqrt(2 * self.layers))

    # harness contract ------------------------------------------------------------------
    @property
    def needs_task_id(self) -> bool:
        return False  # no task input; a modulation pool matches keys instead

    @staticmethod
    def scale_width(config: dict, width: int) -> dict:
        """Presets and --param-budget scale the hidden width, keeping the depth; the head
        count drops to the largest divisor of the width that is not above it."""
        scaled = dict(config)
        width = max(1, int(width))
        scaled["hidden"] = width
        scaled["heads"] = _largest_divisor_at_most(
            width, int(config.get("heads", DEFAULTS["heads"]))
        )
        return scaled

    def predict(self, observations: torch.Tensor, task, generator=None) -> torch.Tensor:
        raise NotImplementedError(
            "the dt learner acts on histories (batch_kind 'segments'): the harness calls "
            "predict_segment with the last context steps, not predict on single observations"
        )

    # modulation hooks ------------------------------------------------------------------
    def lora_layers(self) -> list[LoRALinear]:
        return [m for m in self.modules() if isinstance(m, LoRALinear)]

    def add_adapters(
        self, count: int, rank: int, alpha: float | None = None, ff_source: str = "output"
    ) -> None:
        """Give every Q, V and MLP up-projection ``count`` LoRA adapters (alpha None = 2 rank)."""
        alpha = 2.0 * rank if alpha is None else float(alpha)
        for block in self.blocks:
            block.attn.q.add_adapters(count, rank, alpha, source="input")
            block.attn.v.add_adapters(count, rank, alpha, source="input")
            block.mlp.up.add_adapters(count, rank, alpha, source=ff_source)

    @property
    def num_adapters(self) -> int:
        layers = self.lora_layers()
        return layers[0].num_adapters if layers else 0

    def attach_selector(self, selector: nn.Module | None) -> None:
        """A module with ``select(query, training, action_mask=None) -> (B,) int64`` and,
        optionally, ``action_dims(index) -> (B, act_dim) bool``; it becomes a submodule."""
        self.selector = selector

    def set_adapter_selection(self, index: torch.Tensor | None) -> None:
        """One adapter per sample ((B,) int64), or None for the bare backbone."""
        if index is None:
            for layer in self.lora_layers():
                layer.set_selection(None, None)
            return
        ids, inverse = torch.unique(index, sorted=True, return_inverse=True)
        ids = [int(i) for i in ids.tolist()]
        if ids and (ids[0] < 0 or ids[-1] >= self.num_adapters):
            raise ValueError(f"adapter index out of range 0..{self.num_adapters - 1}: {ids}")
        for layer in self.lora_layers():
            layer.set_selection(ids, inverse)

    @staticmethod
    def is_backbone_parameter(name: str) -> bool:
        return not (".lora_A." in name or ".lora_B." in name or name.startswith("selector."))

    def backbone_named_parameters(self) -> list[tuple[str, nn.Parameter]]:
        return [(n, p) for n, p in self.named_parameters() if self.is_backbone_parameter(n)]

    def backbone_state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v for k, v in self.state_dict().items() if self.is_backbone_parameter(k)}

    def load_backbone_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Load the backbone (every non-LoRA, non-selector tensor); extra keys such as a
        saved pool's are ignored, a missing backbone key is an error."""
        wanted = self.backbone_state_dict()
        missing = [k for k in wanted if k not in state]
        if missing:
            raise KeyError(f"backbone state dict lacks {len(missing)} keys, e.g. {missing[:3]}")
        self.load_state_dict({**self.state_dict(), **{k: state[k] for k in wanted}}, strict=True)

    def freeze_backbone(self, frozen: bool = True) -> None:
        for _, param in self.backbone_named_parameters():
            param.requires_grad_(not frozen)
            if frozen:
                param.grad = None

    def optimizer_groups(self, weight_decay: float) -> list[dict]:
        """L2M's (minGPT's) split: weight decay on nn.Linear weights only; biases,
        LayerNorms, embeddings and raw parameters (LoRA adapters, keys, position bias)
        are not decayed. Always every parameter (frozen ones have no grad, so AdamW
        skips them), so the optimizer's structure never depends on what is frozen."""
        linear_weights = {id(m.weight) for m in self.modules() if isinstance(m, nn.Linear)}
        decay, no_decay = [], []
        for _, param in self.named_parameters():
            (decay if id(param) in linear_weights else no_decay).append(param)
        return [
            {"params": decay, "weight_decay": float(weight_decay)},
            {"params": no_decay, "weight_decay": 0.0},
        ]

    # the network -------------------------------------------------------------------------
    def _embed(self, segment: dict[str, torch.Tensor], action_tokens: torch.Tensor) -> torch.Tensor:
        """(B, K, n, h) token embeddings after the timestep embedding and ``embed_ln``."""
        observations = segment["observations"].to(self.embed_state.weight.dtype)
        timesteps = segment["timesteps"].long().clamp(0, self.max_episode_length - 1)
        time = self.embed_timestep(timesteps)
        returns = (segment["returns_to_go"].to(observations.dtype) / self.return_scale).unsqueeze(
            -1
        )
        rewards = (segment["rewards"].to(observations.dtype) / self.return_scale).unsqueeze(-1)
        state = self.embed_state(observations) + time
        rtg = self.embed_return(returns) + time
        reward = self.embed_reward(rewards) + time
        actions = self.embed_action(action_tokens)
        if self.a_pos_embds:
            actions = actions + self.embed_action_position.weight
        actions = actions + time.unsqueeze(2)
        tokens = torch.cat(
            [state.unsqueeze(2), rtg.unsqueeze(2), actions, reward.unsqueeze(2)], dim=2
        )
        return self.embed_ln(tokens)

    @staticmethod
    def _masked_mean_state(tokens: torch.Tensor, step_mask: torch.Tensor) -> torch.Tensor:
        weight = step_mask.to(tokens.dtype).unsqueeze(-1)
        return (tokens[:, :, 0] * weight).sum(dim=1) / weight.sum(dim=1).clamp_min(1.0)

    @staticmethod
    def _allowed(real: torch.Tensor, start: int, stop: int) -> torch.Tensor:
        """(B, 1, stop - start, stop): which keys 0 .. stop-1 the queries start .. stop-1
        attend to, given ``real`` (B, L) tokens: a token sees earlier real tokens and itself
        (a padded token sees only itself: no NaN)."""
        queries = torch.arange(start, stop, device=real.device).unsqueeze(1)
        keys = torch.arange(stop, device=real.device).unsqueeze(0)
        allowed = ((keys <= queries).unsqueeze(0) & real[:, None, :stop]) | (keys == queries)
        return allowed.unsqueeze(1)

    def _blocks(
        self, x: torch.Tensor, allowed: torch.Tensor, caches: list[dict] | None = None
    ) -> torch.Tensor:
        for index, block in enumerate(self.blocks):
            x = block(x, allowed, None if caches is None else caches[index])
        return self.ln_f(x)

    def _transformer(self, tokens: torch.Tensor, step_mask: torch.Tensor) -> torch.Tensor:
        batch, steps, per_step, hidden = tokens.shape
        length = steps * per_step
        x = self.drop(tokens.reshape(batch, length, hidden) + self.position_bias)
        real = step_mask.bool().repeat_interleave(per_step, dim=1)  # (B, L)
        hidden_states = self._blocks(x, self._allowed(real, 0, length))
        return hidden_states.view(batch, steps, per_step, hidden)

    def _select(self, query: torch.Tensor, training: bool, action_mask=None) -> torch.Tensor | None:
        if self.selector is None:
            self.set_adapter_selection(None)
            return None
        index = self.selector.select(query, training=training, action_mask=action_mask)
        self.set_adapter_selection(index)
        return index

    def query_embedding(self, segment: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, h): masked mean over the context of the state-token input embeddings (a
        state token depends on the state and timestep only, so the segment's returns,
        rewards and actions do not enter it)."""
        observations = segment["observations"]
        pad = torch.full(
            (*observations.shape[:2], self.act_dim),
            self.tokenizer.pad_token,
            dtype=torch.long,
            device=observations.device,
        )
        if "returns_to_go" not in segment:
            segment = {**segment, "returns_to_go": torch.zeros_like(segment["rewards"])}
        return self._masked_mean_state(self._embed(segment, pad), segment["mask"].bool())

    def action_tokens(
        self, actions: torch.Tensor, dims: torch.Tensor, step_mask: torch.Tensor
    ) -> torch.Tensor:
        """L2M's action tokens: each real dimension's bin, the token of 0.0 for a dimension
        the task lacks, the pad token for every dimension of a padded step.
        ``dims``: (..., act_dim) which dimensions are real; ``step_mask``: (...) real steps."""
        values = torch.where(dims.bool(), actions, torch.zeros_like(actions))
        steps = step_mask.bool().unsqueeze(-1).expand(values.shape)
        return self.tokenizer.encode(values, steps).to(actions.device)

    def highest_target(self) -> float:
        target = self.config["target_return"]
        return max(float(v) for v in target.values()) if isinstance(target, dict) else float(target)

    def evaluation_returns(self, segment: dict[str, torch.Tensor], index) -> torch.Tensor:
        """(B, K) returns-to-go: the segment's own when given; else each sample's target
        (its matched modulator's, or the highest configured one) minus the return received
        before each step, never above the target (L2M's ``min(previous - reward, target)``)."""
        if "returns_to_go" in segment:
            return segment["returns_to_go"]
        received = segment["returns_received"].to(segment["observations"].dtype)
        target = torch.full(
            (received.shape[0],),
            self.highest_target(),
            dtype=received.dtype,
            device=received.device,
        )
        if index is not None and hasattr(self.selector, "target_return"):
            matched = self.selector.target_return(index).to(received.dtype)
            target = torch.where(torch.isnan(matched), target, matched)
        return torch.minimum(target[:, None] - received, target[:, None])

    @torch.no_grad()
    def select_adapters(self, segment: dict[str, torch.Tensor]) -> torch.Tensor | None:
        """The adapter the selector picks for each segment at evaluation (None: no pool)."""
        if self.selector is None:
            return None
        return self.selector.select(self.query_embedding(segment), training=False)

    def action_logits(
        self,
        segment: dict[str, torch.Tensor],
        action_tokens: torch.Tensor,
        training: bool | None = None,
    ) -> torch.Tensor:
        """(B, K, act_dim, bins) logits of every action token under teacher forcing."""
        step_mask = segment["mask"].bool()
        tokens = self._embed(segment, action_tokens)
        self._select(
            self._masked_mean_state(tokens, step_mask),
            training=self.training if training is None else training,
            action_mask=segment.get("action_mask"),
        )
        hidden = self._transformer(tokens, step_mask)
        return self.action_head(hidden[:, :, 1 : 1 + self.act_dim])

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Cross-entropy over the real action tokens (dims that exist, steps that are real)."""
        valid = batch["action_mask"] > 0
        tokens = self.action_tokens(batch["actions"], valid, batch["mask"])
        logits = self.action_logits(batch, tokens)
        if not bool(valid.any()):
            return logits.sum() * 0.0
        return F.cross_entropy(logits[valid].float(), tokens[valid])

    def importance_output(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The per-example outputs whose Fisher / MAS importance the regularization strategy
        takes: the logits of every real action token under teacher forcing (the categorical
        distributions the cross-entropy fits); tokens that do not exist are zeroed."""
        valid = batch["action_mask"] > 0
        logits = self.action_logits(batch, self.tokenizer.encode(batch["actions"], valid))
        return {"logits": logits * valid.unsqueeze(-1).to(logits.dtype)}

    def _eval_action_dims(self, segment: dict[str, torch.Tensor], index) -> torch.Tensor:
        """(B, K, act_dim) bool: which action tokens of the segment are real."""
        observations = segment["observations"]
        step_mask = segment["mask"].bool()
        if segment.get("action_mask") is not None:
            return (segment["action_mask"] > 0) & step_mask.unsqueeze(-1)
        dims = None
        if index is not None and hasattr(self.selector, "action_dims"):
            dims = self.selector.action_dims(index)
        if dims is None:
            dims = torch.ones(
                observations.shape[0], self.act_dim, dtype=torch.bool, device=observations.device
            )
        return dims.bool().unsqueeze(1) & step_mask.unsqueeze(-1)

    def set_action_selection(self, rule: str) -> None:
        """How evaluation picks each action token (``ACTION_SELECTIONS``); it never enters
        training, so a trained learner can be evaluated under each rule."""
        rule = str(rule)
        if rule not in ACTION_SELECTIONS:
            raise ValueError(
                f"dt action_selection must be one of {ACTION_SELECTIONS}, not {rule!r}"
            )
        self.action_selection = rule
        self.config = {**self.config, "action_selection": rule}

    def _choose(
        self, logits: torch.Tensor, generator: torch.Generator | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(token, value) of each row's action dimension from its (B, bins) logits, by
        ``action_selection``; the value is the token's decoded value, except under "mean"."""
        if self.action_selection == "argmax":
            token = logits.argmax(dim=-1)
            return token, self.tokenizer.decode(token).to(logits.device)
        probabilities = logits.float().softmax(dim=-1)
        if self.action_selection == "sample":
            token = torch.multinomial(probabilities, 1, generator=generator)[:, 0]
            return token, self.tokenizer.decode(token).to(logits.device)
        centres = self.tokenizer.centres().to(device=logits.device)
        value = (probabilities * centres).sum(dim=-1)
        return self.tokenizer.encode(value).to(logits.device), value

    def _cached_logits(self, segment: dict[str, torch.Tensor], tokens: torch.Tensor):
        """``logits(dim)``: the (B, bins) logits of the current step's action dimension
        ``dim`` from the token before it, each token of the context through the blocks once.

        Attention is causal, so the hidden state of the token before a_dim depends on the
        tokens up to it only: the context up to the current step's return token goes through
        once (its keys and values kept per block), then each call adds the tokens from there
        to the one before a_dim (the action tokens chosen since, read from ``tokens``, which
        the caller fills in as it decides). ``dim`` must grow from call to call."""
        step_mask = segment["mask"].bool()
        batch, steps = step_mask.shape
        per_step = self.tokens_per_step
        real = step_mask.repeat_interleave(per_step, dim=1)  # (B, L)
        current_step = (steps - 1) * per_step  # the position of the current step's state token
        caches: list[dict] = [{} for _ in self.blocks]
        current = {
            key: segment[key][:, -1:]
            for key in ("observations", "timesteps", "returns_to_go", "rewards")
        }
        done = 0  # the positions whose keys and values the caches hold

        def logits(dim: int) -> torch.Tensor:
            nonlocal done
            stop = current_step + 2 + dim  # through the token before a_dim
            if done <= current_step:  # the context, the current step's state and return
                x = self._embed(segment, tokens).reshape(batch, steps * per_step, -1)[:, :stop]
            else:  # the current step again: its action tokens were chosen since
                x = self._embed(current, tokens[:, -1:]).reshape(batch, per_step, -1)
                x = x[:, done - current_step : stop - current_step]
            x = self.drop(x + self.position_bias)
            hidden = self._blocks(x, self._allowed(real, done, stop), caches)
            done = stop
            return self.action_head(hidden[:, -1])

        return logits

    @torch.no_grad()
    def predict_segment(
        self, segment: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """(B, act_dim) actions in [-1, 1] for the segment's last step, one action dimension
        after the other (``action_selection``: argmax by default; ``generator`` is the
        evaluation's stream "sample" draws from); non-existent dimensions come back as 0."""
        observations = segment["observations"]
        step_mask = segment["mask"].bool()
        index = self._select(self.query_embedding(segment), training=False)
        segment = {**segment, "returns_to_go": self.evaluation_returns(segment, index)}
        real = self._eval_action_dims(segment, index)
        tokens = self.action_tokens(segment["actions"], real, step_mask)
        zero = self.tokenizer.encode(torch.zeros(1)).item()
        tokens[:, -1] = zero  # the current step's action is what we predict (L2M: zeros until then)
        now = real[:, -1]
        values = torch.zeros(now.shape, dtype=torch.float32, device=observations.device)
        logits_of = self._cached_logits(segment, tokens) if self.cache_keys else None
        for dim in range(self.act_dim):
            if not bool(now[:, dim].any()):
                continue
            if logits_of is not None:
                logits = logits_of(dim)
            else:  # the whole context again for every dimension
                hidden = self._transformer(self._embed(segment, tokens), step_mask)
                logits = self.action_head(hidden[:, -1, 1 + dim])  # the token before a_dim
            token, value = self._choose(logits, generator)
            tokens[:, -1, dim] = torch.where(
                now[:, dim], token, torch.full_like(tokens[:, -1, dim], zero)
            )
            values[:, dim] = value.float()
        return torch.where(now, values, torch.zeros_like(values)).to(observations.dtype)
