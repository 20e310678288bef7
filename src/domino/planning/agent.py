"""Model-predictive control with batched CEM: contexts from real history, adaptive heads, TS-∞ particles.

Per control step and per env (all B envs in one batch):

1. the context is computed ONCE from the env's last ``model.history`` real (Δs, a) pairs
   (``model.encode``) and held fixed during imagination (appendix B.1, D.1);
2. the prediction head is chosen by adaptive planning (appendix D.4, after T-MCL): the head whose
   predicted mean has the lowest MSE on the env's last ``adapt_window`` real transitions of this
   episode, each scored with the context the agent had when it took that action. The MSE is taken
   in raw observation space per ensemble member and averaged over members. Before an episode has
   any transition there is nothing to score, so head 0 is used (documented choice; it keeps the
   head a single index per env, which is what ``predict`` takes);
3. the planner (``search.py``: CEM or iCEM by ``kind``) scores each candidate by imagined rollouts,
   with one of three ``propagation`` modes; the score is the undiscounted sum of the known reward
   over the horizon, averaged over the rollouts; with a termination fn a rollout's rewards after
   its terminating step do not count (the terminating step's own reward does, as in the env); what
   every imagined step of a planning call shares (the context part of the first layer, each env's head,
   the normalisers folded into the weights: ``WorldModel.fixed_parts``) is computed once per call:

   * ``ts_inf`` (PETS, the default): ``particles`` rollouts, each fixed to one ensemble member for
     the whole horizon (``particles / E`` per member), next = mean + std·ε. Cost: ``particles``
     model evaluations (one member's MLP on one row) per candidate per step.
   * ``mean``: one deterministic rollout per member (next = the member's mean; no sampling noise;
     ``particles`` is ignored, it is E). Cost: E evaluations per candidate per step.
   * ``average``: ONE rollout per candidate whose next state is the average of the E members'
     mean predictions from the same state (no noise). Cost: E evaluations per candidate per step
     (every member runs on the one state), but a single imagined trajectory.
4. the executed action is the first action of the planner's ``PlanResult.action`` (CEM: the final
   mean; iCEM: the best sequence found); the final mean is kept, shifted by one step, as the next
   step's warm start, and iCEM's kept elites (shifted) are carried per env to the next step.

``adapt_window`` defaults to 10 = H_past: D.4 leaves N to T-MCL's settings, and 10 recent
transitions is the amount of real data the context itself is computed from.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from dataclasses import dataclass, field
from typing import Iterator, Sequence

import numpy as np
import torch

from domino.planning.cem import CEMConfig
from domino.planning.imagine import ModelRollout, RewardFn, TerminationFn
from domino.data.windows import ContextWindow
from domino.planning.model import History, PlanningModel, check_model
from domino.planning.optimizer import PlanResult, shift_plan
from domino.planning.search import index_mask, reset_state, search, shift_state

HEAD_SELECTIONS = ("adaptive", "average")
PROPAGATIONS = ("ts_inf", "mean", "average")
# precision -> float32 matmul precision while planning; "bf16" keeps fp32 matmuls but runs the model's
# imagined steps under bfloat16 autocast (on this CPU build, "medium" leaves bmm/mm in fp32: measured)
PRECISIONS = {"fp32": "highest", "high": "high", "medium": "medium", "bf16": "highest"}


def check_options(particles: int, propagation: str, head_selection: str, adapt_window: int, precision: str) -> None:
    """Raise ValueError naming the field and its valid values (``PROPAGATIONS``, ``HEAD_SELECTIONS``,
    ``PRECISIONS``) for an agent option that cannot run; the one check of these values (``PlannerConfig``
    and ``MPCAgent`` both call it; the multiple of the ensemble size needs the model: the agent's)."""
    for name, value, valid in (("propagation", propagation, PROPAGATIONS),
                               ("head_selection", head_selection, HEAD_SELECTIONS),
                               ("precision", precision, tuple(PRECISIONS))):
        if value not in valid:
            raise ValueError(f"{name} must be one of {', '.join(valid)}, got {value!r}")
    for name, value in (("particles", particles), ("adapt_window", adapt_window)):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")


@dataclass
class PlannerConfig:
    """CEM-MPC: the optimiser's values (``optimizer``, a :class:`CEMConfig`: CEM or iCEM; appendix D.1: 200
    candidates, horizon 30; the rest from the release) and how the agent imagines and scores candidates.

    In ``config.yaml``, presets and ``--set`` the two are one flat ``planner`` section (``planner.horizon``,
    ``planner.particles``): ``domino.config`` routes each key to its owner.
    """

    optimizer: CEMConfig = field(default_factory=CEMConfig)
    particles: int = 20  # TS-inf: particles / ensemble_size per member
    propagation: str = "ts_inf"  # "ts_inf" (PETS particles), "mean" (one noise-free rollout per member), "average"
    head_selection: str = "adaptive"  # "adaptive" (appendix D.4) or "average"
    adapt_window: int = 10  # last real transitions used to pick the head
    precision: str = "fp32"  # "fp32", "high"/"medium" (matmul precision hints) or "bf16" (bfloat16 autocast of the imagined step)
    compile: bool = False  # torch.compile the imagined rollout

    def __post_init__(self) -> None:
        check_options(self.particles, self.propagation, self.head_selection, self.adapt_window, self.precision)

    def validate(self) -> "PlannerConfig":
        """Every value again (the optimiser's included), for a config changed after construction; return self."""
        self.optimizer.validate()
        self.__post_init__()
        return self

    @classmethod
    def agent_fields(cls) -> tuple[str, ...]:
        """The agent's own field names (not the optimiser's), in order."""
        return tuple(f.name for f in dataclasses.fields(cls) if f.name != "optimizer")


def _backend_precisions() -> dict[tuple[str, str], str]:
    """The new-API fp32 precisions ("ieee", "tf32", "bf16", ...) of the matmul backends present."""
    out = {}
    for backend in ("mkldnn", "cuda"):
        mod = getattr(torch.backends, backend, None)
        matmul = getattr(mod, "matmul", None)
        if matmul is not None and hasattr(matmul, "fp32_precision"):
            out[(backend, "matmul")] = matmul.fp32_precision
    return out


@contextlib.contextmanager
def matmul_precision(precision: str) -> Iterator[None]:
    """Set ``torch.set_float32_matmul_precision`` for the block ('fp32' | 'high' | 'medium' | 'bf16'), then restore it."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; valid: {', '.join(PRECISIONS)}")
    try:
        old: str | None = torch.get_float32_matmul_precision()
    except RuntimeError:  # the caller mixed the legacy and the per-backend APIs: restore per backend
        old = None
    saved = _backend_precisions()
    torch.set_float32_matmul_precision(PRECISIONS[precision])
    try:
        yield
    finally:
        if old is not None:
            torch.set_float32_matmul_precision(old)
        else:
            for (backend, op), value in saved.items():
                setattr(getattr(getattr(torch.backends, backend), op), "fp32_precision", value)


def _model_device(model: object) -> torch.device:
    if isinstance(model, torch.nn.Module):
        for p in model.parameters():
            return p.device
    return torch.device("cpu")


class MPCAgent:
    """CEM-MPC over a :class:`PlanningModel` for ``num_envs`` envs stepped together."""

    def __init__(
        self,
        model: PlanningModel,
        reward_fn: RewardFn,
        termination_fn: TerminationFn | None,
        cem: CEMConfig,
        num_envs: int,
        act_dim: int,
        particles: int = 20,
        head_selection: str = "adaptive",
        adapt_window: int = 10,
        generator: torch.Generator | None = None,
        seed: int = 0,
        precision: str = "fp32",
        compile: bool = False,
        device: str | torch.device | None = None,
        action_low: float = -1.0,
        action_high: float = 1.0,
        propagation: str = "ts_inf",
    ) -> None:
        check_model(model)
        check_options(particles, propagation, head_selection, adapt_window, precision)
        if num_envs < 1 or act_dim < 1:
            raise ValueError(f"num_envs and act_dim must be >= 1, got {num_envs}, {act_dim}")
        e = int(model.ensemble_size)
        if propagation == "ts_inf" and particles % e:
            raise ValueError(f"particles ({particles}) must be a positive multiple of ensemble_size ({e})")
        if not action_low < action_high:
            raise ValueError(f"need action_low < action_high, got [{action_low}, {action_high}]")
        self.model, self.reward_fn, self.termination_fn = model, reward_fn, termination_fn
        self.cem, self.num_envs, self.act_dim = cem, int(num_envs), int(act_dim)
        self.particles, self.head_selection, self.adapt_window = int(particles), head_selection, int(adapt_window)
        self.propagation = propagation
        self.low, self.high = float(action_low), float(action_high)
        self.device = torch.device(device) if device is not None else _model_device(model)
        self.generator = generator if generator is not None else torch.Generator(self.device).manual_seed(seed)
        self.rollout = ModelRollout(model, reward_fn, termination_fn, self.particles, propagation, precision,
                                    self.generator, compile)
        self.obs_dim: int | None = None
        self.plan_ms = 0.0  # wall time of the last act()
        self.last_heads = np.zeros(self.num_envs, dtype=np.int64)  # −1 = averaged over heads
        self.last_context: torch.Tensor | None = None  # [B, C]
        self._conf: torch.Tensor | None = None  # [B, k] true confounders (read by oracle-context only)
        self._ctx_fresh = False
        self._plan = torch.full((self.num_envs, cem.horizon, self.act_dim), 0.5 * (self.low + self.high),
                                device=self.device)  # [B, T, A] warm start
        self._planner_state = None  # what the planner carries between control steps (iCEM: kept elites)
        self.last_plan: PlanResult | None = None

    @classmethod
    def from_config(cls, model: PlanningModel, reward_fn: RewardFn, termination_fn: TerminationFn | None,
                    planner: PlannerConfig, num_envs: int, act_dim: int, seed: int = 0, **kwargs) -> "MPCAgent":
        """The agent of a run's ``planner`` section (its optimiser and its options); ``kwargs``: ``generator``,
        ``device``, ``action_low``, ``action_high``."""
        return cls(model, reward_fn, termination_fn, planner.optimizer, num_envs=num_envs, act_dim=act_dim,
                   particles=planner.particles, head_selection=planner.head_selection,
                   adapt_window=planner.adapt_window, seed=seed, precision=planner.precision,
                   compile=planner.compile, propagation=planner.propagation, **kwargs)

    # -- buffers -----------------------------------------------------------------------------
    def _ensure(self, obs_dim: int) -> None:
        if self.obs_dim is not None:
            if obs_dim != self.obs_dim:
                raise ValueError(f"observation dim {obs_dim} differs from the first one seen ({self.obs_dim})")
            return
        self.obs_dim = obs_dim
        b, hp, n, a, c = self.num_envs, int(self.model.history), self.adapt_window, self.act_dim, int(self.model.context_size)
        z = lambda *s: torch.zeros(*s, device=self.device)  # noqa: E731
        self._window = ContextWindow(b, hp, obs_dim, a, self.device)  # the encoder's (Δs, a) history
        self._r_obs, self._r_act, self._r_next = z(b, n, obs_dim), z(b, n, a), z(b, n, obs_dim)  # newest last
        self._r_ctx = z(b, n, c)
        self._r_count = torch.zeros(b, dtype=torch.long, device=self.device)

    def _as_tensor(self, x: np.ndarray, dim: int | None, name: str) -> torch.Tensor:
        t = torch.as_tensor(np.asarray(x, dtype=np.float32), device=self.device)
        if t.ndim != 2 or t.shape[0] != self.num_envs or (dim is not None and t.shape[1] != dim):
            want = f"[{self.num_envs}, {dim if dim is not None else 'o'}]"
            raise ValueError(f"{name} must have shape {want}, got {tuple(t.shape)}")
        return t

    def history(self) -> History:
        """The current history windows [B, Hp, ...] of every env (zero-padded, oldest end)."""
        return self._window.history(self._conf)

    def set_confounders(
        self, values: np.ndarray | None, indices: Sequence[int] | np.ndarray | None = None
    ) -> None:
        """The true confounders [B, k] of the envs' current episodes (rows of ``indices`` only: [n, k]).

        Set after every env reset (``rollout`` does); ``history()`` carries them. Only a model that
        reads ``History.confounders`` (oracle-context) uses them; ``None`` forgets them.
        """
        if values is None:
            self._conf = None
            return
        v = torch.as_tensor(np.asarray(values, dtype=np.float32), device=self.device)
        mask = index_mask(indices, self.num_envs)  # validates the indices
        idx = np.flatnonzero(mask) if indices is None or np.asarray(indices).dtype == bool else np.asarray(indices)
        idx = idx.astype(np.int64).reshape(-1)  # row i of ``values`` -> env idx[i]
        if v.ndim != 2 or v.shape[0] != idx.size:
            raise ValueError(f"confounders must have shape [{idx.size}, k], got {tuple(v.shape)}")
        if indices is None:
            self._conf = v.clone()
            return
        if self._conf is None or self._conf.shape[1] != v.shape[1]:
            raise ValueError("set every env's confounders (indices=None) before setting some of them")
        conf = self._conf.clone()
        conf[torch.as_tensor(idx, device=self.device)] = v
        self._conf = conf

    # -- API ---------------------------------------------------------------------------------
    def reset(self, indices: Sequence[int] | np.ndarray | None = None) -> None:
        """Forget the history, recent transitions and warm-start plan of these envs (None = all)."""
        m = torch.as_tensor(index_mask(indices, self.num_envs), device=self.device)
        with torch.inference_mode():  # the buffers are inference tensors
            self._plan[m] = 0.5 * (self.low + self.high)
            self._planner_state = reset_state(self._planner_state, m)
            if self.obs_dim is not None:
                self._window.reset(m)
                for buf in (self._r_obs, self._r_act, self._r_next, self._r_ctx):
                    buf[m] = 0.0
                self._r_count[m] = 0
        self._ctx_fresh = False

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Plan for every env from observations [B, o]; returns the first planned actions [B, a]."""
        t0 = time.perf_counter()
        with torch.inference_mode(), matmul_precision(self.precision):
            s = self._as_tensor(obs, None, "obs")
            self._ensure(s.shape[1])
            ctx = self._encode()  # [B, C]
            head = self._select_heads()  # [B] or None
            res = search(self.rollout.objective(s, ctx, head), self._plan, self.cem, self.generator, self.low, self.high,
                         self._planner_state)
            self._plan = shift_plan(res.mean, fill=0.5 * (self.low + self.high))  # 0 in the [−1, 1] box
            self._planner_state = shift_state(res.state)
            self.last_plan = res
            self.last_context, self._ctx_fresh = ctx, True
            action = res.action[:, 0].clamp(self.low, self.high).cpu().numpy()
        self.plan_ms = 1e3 * (time.perf_counter() - t0)
        return action

    def observe(self, obs: np.ndarray, act: np.ndarray, next_obs: np.ndarray) -> None:
        """Append one real transition per env (obs [B, o], act [B, a], next_obs [B, o])."""
        with torch.inference_mode():
            s = self._as_tensor(obs, None, "obs")
            self._ensure(s.shape[1])
            a = self._as_tensor(act, self.act_dim, "act")
            s2 = self._as_tensor(next_obs, self.obs_dim, "next_obs")
            if self._ctx_fresh and self.last_context is not None:
                ctx = self.last_context  # the context the action was planned with
            elif self.head_selection == "adaptive" and int(self.model.num_heads) > 1:
                ctx = self._encode()  # observe() without act(): the context before this transition
            else:
                ctx = torch.zeros(self.num_envs, self._r_ctx.shape[-1], device=self.device)  # never read
            self._ctx_fresh = False
            push = lambda buf, x: torch.cat([buf[:, 1:], x.unsqueeze(1)], dim=1)  # noqa: E731
            self._window.push(s, a, s2)
            self._r_obs, self._r_act, self._r_next = push(self._r_obs, s), push(self._r_act, a), push(self._r_next, s2)
            self._r_ctx = push(self._r_ctx, ctx)
            self._r_count = (self._r_count + 1).clamp_(max=self.adapt_window)

    @property
    def evaluations_per_candidate_step(self) -> int:
        """Model evaluations (one member's MLP on one row) per candidate per imagined step (``ModelRollout``)."""
        return self.rollout.evaluations_per_candidate_step

    @property
    def precision(self) -> str:
        """The planning precision (``PRECISIONS``); settable between planning calls."""
        return self.rollout.precision

    @precision.setter
    def precision(self, value: str) -> None:
        if value not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {value!r}")
        self.rollout.precision = value

    @property
    def compiled(self) -> bool:
        """Whether the imagined step runs compiled (``compile=True`` and torch.compile worked)."""
        return self.rollout.compiled

    def context(self) -> torch.Tensor:
        """Every env's current context [B, C] from its history window (C = 0 for a model without one)."""
        with torch.inference_mode():
            return self._encode()

    def imagined_returns(self, obs: np.ndarray, actions: torch.Tensor) -> torch.Tensor:
        """Planning scores [B, P] of candidate sequences [B, P, T, A] from obs [B, o] (current contexts/heads)."""
        return self._score(obs, actions, None)

    def imagine(self, obs: np.ndarray, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(planning scores [B, P], imagined states [B, P, T, o]) of candidate sequences [B, P, T, A] from obs
        [B, o] with the current contexts and heads, through the planner's own rollout; a state is the mean
        over the members and particles of that candidate's imagined rollouts."""
        states: list[torch.Tensor] = []
        scores = self._score(obs, actions, states)
        return scores, torch.stack(states, dim=2)

    def _score(self, obs: np.ndarray, actions: torch.Tensor, states: list | None) -> torch.Tensor:
        with torch.inference_mode(), matmul_precision(self.precision):
            s = self._as_tensor(obs, None, "obs")
            self._ensure(s.shape[1])
            return self.rollout.objective(s, self._encode(), self._select_heads(), states)(actions.to(self.device))

    # -- internals ---------------------------------------------------------------------------
    def _encode(self) -> torch.Tensor:
        if int(self.model.context_size) == 0:
            return torch.zeros(self.num_envs, 0, device=self.device)
        return self.model.encode(self.history())  # [B, C]

    def _select_heads(self) -> torch.Tensor | None:
        """Per-env head [B] by the lowest recent MSE (adaptive), or None (average over heads)."""
        b, h = self.num_envs, int(self.model.num_heads)
        if self.head_selection == "average":
            self.last_heads = np.full(b, -1, dtype=np.int64)
            return None
        heads = torch.zeros(b, dtype=torch.long, device=self.device)
        if h > 1 and bool((self._r_count > 0).any()):
            heads = torch.where(self._r_count > 0, self._head_errors().argmin(dim=1), heads)
        self.last_heads = heads.cpu().numpy()
        return heads

    def head_errors(self) -> torch.Tensor:
        """MSE [B, H] of each head's predicted mean over each env's recent real transitions (member-averaged)."""
        if self.obs_dim is None:
            raise ValueError("no transitions observed yet")
        with torch.inference_mode():
            return self._head_errors()

    def _head_errors(self) -> torch.Tensor:
        b, h, n, e = self.num_envs, int(self.model.num_heads), self.adapt_window, int(self.model.ensemble_size)
        o, a, c = self.obs_dim, self.act_dim, self._r_ctx.shape[-1]
        rows = b * h * n  # one row per (env, head, transition): each with its own context
        rep = lambda x, d: x[:, None].expand(b, h, n, d).reshape(rows, d)  # noqa: E731
        s = rep(self._r_obs, o)[None, :, None].expand(e, rows, 1, o)  # [E, BHN, 1, o]
        act = rep(self._r_act, a)[None, :, None].expand(e, rows, 1, a)
        head = torch.arange(h, device=self.device)[None, :, None].expand(b, h, n).reshape(rows)
        mean, _ = self.model.predict(s, act, rep(self._r_ctx, c), head)  # [E, BHN, 1, o]
        err = (mean[:, :, 0] - rep(self._r_next, o)[None]).pow(2).mean(-1).mean(0).view(b, h, n)  # [B, H, N]
        valid = torch.arange(n, device=self.device)[None] >= (n - self._r_count)[:, None]  # [B, N] newest last
        err = torch.where(valid[:, None], err, torch.zeros((), device=self.device))
        return err.sum(-1) / self._r_count.clamp(min=1)[:, None].to(err.dtype)

class RandomAgent:
    """Uniform random actions in [−1, 1] with the MPCAgent API (iteration 0 of Algorithm 1)."""

    def __init__(self, act_dim: int, num_envs: int, seed: int = 0) -> None:
        self.act_dim, self.num_envs = int(act_dim), int(num_envs)
        self.rng = np.random.default_rng(seed)
        self.plan_ms = 0.0
        self.last_heads = np.full(self.num_envs, -1, dtype=np.int64)

    def reset(self, indices: Sequence[int] | np.ndarray | None = None) -> None:
        """No state to forget."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Uniform actions [B, a]."""
        obs = np.asarray(obs)
        if obs.ndim != 2 or obs.shape[0] != self.num_envs:
            raise ValueError(f"obs must have shape [{self.num_envs}, o], got {obs.shape}")
        return self.rng.uniform(-1.0, 1.0, size=(self.num_envs, self.act_dim)).astype(np.float32)

    def observe(self, obs: np.ndarray, act: np.ndarray, next_obs: np.ndarray) -> None:
        """Nothing to remember."""
