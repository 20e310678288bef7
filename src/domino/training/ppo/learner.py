"""The PPO learner: actor-critic, Adam, observation/reward normalisers and λ; acting, rollout collection into a GAE
batch, the update and its checkpoint state."""

from __future__ import annotations

import numpy as np
import torch

from domino.training.ppo.config import PPOConfig
from domino.training.ppo.encoder import FrozenEncoder
from domino.training.ppo.networks import ActorCritic, RunningMeanStd, gaussian_log_prob
from domino.training.ppo.runner import VecRunner
from domino.training.ppo.update import Batch, adapt_kl_coef, annealed, check_finite, explained_variance, gae, run_epochs

class PPOLearner:
    """Policy, value, optimiser and normalisers; ``collect`` runs lockstep envs, ``update`` is one PPO update."""

    def __init__(self, cfg: PPOConfig, obs_dim: int, act_dim: int, encoder: FrozenEncoder | None = None,
                 act_low: np.ndarray | float = -1.0, act_high: np.ndarray | float = 1.0) -> None:
        self.cfg, self.obs_dim, self.act_dim, self.encoder = cfg, int(obs_dim), int(act_dim), encoder
        self.device = torch.device(cfg.device)
        self.context_size = encoder.context_size if encoder is not None else 0
        self.net = ActorCritic(self.obs_dim + self.context_size, self.act_dim, cfg.hidden, cfg.log_std_init).to(self.device)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr, eps=cfg.adam_eps, foreach=True)
        self.obs_rms = RunningMeanStd((self.obs_dim,))
        self.ret_rms = RunningMeanStd(())
        self.kl_coef = float(cfg.kl_coef_init)
        self.updates_done = 0
        self.low = np.broadcast_to(np.asarray(act_low, np.float32), (self.act_dim,)).copy()
        self.high = np.broadcast_to(np.asarray(act_high, np.float32), (self.act_dim,)).copy()
        self._low_t, self._high_t = (torch.as_tensor(b, device=self.device) for b in (self.low, self.high))
        self._obs_mean = self._obs_std = None

    # -- acting ----------------------------------------------------------------------------------
    def _refresh_obs_stats(self) -> None:
        """Torch copies of the running mean / std (normalisation runs in torch: small numpy ops cost more)."""
        self._obs_mean = torch.as_tensor(self.obs_rms.mean, dtype=torch.float32, device=self.device)
        self._obs_std = torch.as_tensor(np.sqrt(self.obs_rms.var + 1e-8), dtype=torch.float32, device=self.device)

    def normalise_obs(self, obs: np.ndarray) -> torch.Tensor:
        """Raw obs [B, o] -> normalised, clipped obs [B, o] (a tensor on the learner's device)."""
        x = torch.as_tensor(np.asarray(obs, np.float32), device=self.device)
        if not self.cfg.norm_obs:
            return x.clone()
        if getattr(self, "_obs_mean", None) is None:
            self._refresh_obs_stats()
        return ((x - self._obs_mean) / self._obs_std).clamp_(-self.cfg.obs_clip, self.cfg.obs_clip)

    def _input(self, obs_n: torch.Tensor, ctx: torch.Tensor | None) -> torch.Tensor:
        return obs_n if ctx is None else torch.cat([obs_n, ctx], dim=-1)

    def _clip_action(self, a: torch.Tensor) -> np.ndarray:
        return torch.minimum(torch.maximum(a, self._low_t), self._high_t).cpu().numpy()

    @torch.no_grad()
    def act(self, obs: np.ndarray, ctx: torch.Tensor | None = None, deterministic: bool = True,
            generator: torch.Generator | None = None) -> np.ndarray:
        """Actions [B, a] for raw observations [B, o] (normalised with the frozen running stats), clipped to the box."""
        mean = self.net.mean(self._input(self.normalise_obs(obs), ctx))
        a = mean if deterministic else mean + self.net.log_std.exp() * torch.randn(mean.shape, generator=generator, device=self.device)
        return self._clip_action(a)

    # -- collection ------------------------------------------------------------------------------
    def collect(self, runner: VecRunner, steps: int, generator: torch.Generator) -> tuple[Batch, list[float]]:
        """``steps`` lockstep steps of every env of ``runner``; (GAE batch, returns of the episodes completed)."""
        cfg, dev = self.cfg, self.device
        B = runner.num_envs
        xs, acts, logps, means, values = [], [], [], [], []
        rewards = np.zeros((steps, B), np.float32)
        ended = np.zeros((steps, B), np.float32)
        finished: list[float] = []
        log_std = self.net.log_std.detach()
        std = log_std.exp()
        for t in range(steps):
            obs = runner.obs
            if cfg.norm_obs:
                self.obs_rms.update(obs)
                self._refresh_obs_stats()
            with torch.no_grad():
                ctx = runner.context()
                x = self._input(self.normalise_obs(obs), ctx)
                mean, v = self.net(x)
                a = mean + std * torch.randn(mean.shape, generator=generator, device=dev)
                logp = gaussian_log_prob(a, mean, log_std)
            rew, term, trunc, final_obs = runner.step(self._clip_action(a))
            rewards[t] = self._train_reward(runner, rew, term, trunc, final_obs)
            ended[t] = done = term | trunc
            finished += [float(r) for r in runner.episode_returns_done]
            if cfg.norm_reward:
                runner.discounted[done] = 0.0
            xs.append(x), acts.append(a), logps.append(logp), means.append(mean), values.append(v)
        with torch.no_grad():
            last_v = self.net.value(self._input(self.normalise_obs(runner.obs), runner.context())).cpu().numpy()
        val = torch.stack(values).cpu().numpy()  # [T, B]
        adv = gae(rewards, val, ended, last_v, cfg.gamma, cfg.gae_lambda)
        flat = lambda z: z.reshape(steps * B, *z.shape[2:])  # noqa: E731  [T, B, .] -> [T*B, .]
        tensor = lambda z: flat(torch.as_tensor(z, device=dev))  # noqa: E731
        batch = Batch(x=flat(torch.stack(xs)), act=flat(torch.stack(acts)), logp=flat(torch.stack(logps)),
                      mean=flat(torch.stack(means)), value=tensor(val), adv=tensor(adv), ret=tensor(adv + val))
        return batch, finished

    def _train_reward(self, runner: VecRunner, rew: np.ndarray, term: np.ndarray, trunc: np.ndarray,
                      final_obs: np.ndarray) -> np.ndarray:
        """The rewards [B] the update sees: scaled by the running return std (``norm_reward``), and with
        γ·V(s_final) added where a time limit cut the episode (``bootstrap_truncated``)."""
        cfg = self.cfg
        if cfg.norm_reward:
            runner.discounted = runner.discounted * cfg.gamma + rew
            self.ret_rms.update(runner.discounted)
            rew_t = np.minimum(np.maximum(rew / np.sqrt(self.ret_rms.var + 1e-8), -cfg.reward_clip), cfg.reward_clip)
        else:
            rew_t = rew.astype(np.float64)
        if cfg.bootstrap_truncated and (trunc & ~term).any():
            idx = np.flatnonzero(trunc & ~term)
            with torch.no_grad():
                fctx = runner.final_context
                fx = self._input(self.normalise_obs(final_obs[idx]),
                                 None if fctx is None else fctx[torch.as_tensor(idx, device=self.device)])
                rew_t = rew_t.copy()
                rew_t[idx] += cfg.gamma * self.net.value(fx).cpu().numpy()
        return rew_t

    # -- the update ------------------------------------------------------------------------------
    def schedule(self) -> tuple[float, float]:
        """(lr, clip range) of the next update: linear annealing to 0 over ``total_updates`` (release)."""
        return annealed(self.cfg, self.updates_done)

    def update(self, batch: Batch, generator: torch.Generator) -> dict[str, float]:
        """``epochs`` × ``minibatches`` Adam steps on the batch; the adaptive-KL rule once after them."""
        cfg = self.cfg
        lr, clip = self.schedule()
        for group in self.opt.param_groups:
            group["lr"] = lr
        out, kl_full = run_epochs(self.net, self.opt, cfg, batch, generator, clip, self.kl_coef)
        check_finite(out, self.updates_done + 1)
        if cfg.objective == "adaptive_kl":
            self.kl_coef = adapt_kl_coef(self.kl_coef, kl_full, cfg.kl_target, cfg.kl_alpha, cfg.kl_beta_high, cfg.kl_beta_low)
        out.update(kl=kl_full, kl_coef=self.kl_coef, lr=lr, clip_range=clip, explained_variance=explained_variance(batch),
                   log_std_mean=float(self.net.log_std.detach().mean()))
        self.updates_done += 1
        return out

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "optimizer": self.opt.state_dict(), "obs_rms": self.obs_rms.state_dict(),
                "ret_rms": self.ret_rms.state_dict(), "kl_coef": self.kl_coef, "updates_done": self.updates_done}

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["optimizer"])
        self.obs_rms.load_state_dict(state["obs_rms"])
        self._refresh_obs_stats()
        self.ret_rms.load_state_dict(state["ret_rms"])
        self.kl_coef, self.updates_done = float(state["kl_coef"]), int(state["updates_done"])

