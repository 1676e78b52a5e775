"""How much of PPO's first policy gradient on a residual agent is signal: the gradient of
PPO's surrogate at the zero correction, over many independent rollouts, split into its
mean (what the updates would follow) and its rollout-to-rollout noise.

For each config the trainer's own env, normalization and PPO are built
(:func:`training.learning.train.make_env`, :class:`TrainSpec`), the correction starts at
exactly zero (:func:`training.learning.train.zero_correction`) and the actor stays frozen
while the critic and the normalization statistics learn for ``--warmup`` rollouts (as
``critic_warmup`` does). Then, for each of ``--batches`` further rollouts (the critic
still learning, the actor still fixed), the gradient ``g_k`` of PPO's clipped surrogate
at ratio 1 (``-mean(A_norm * log pi)``, the advantages normalized per rollout as SB3's PPO
does) with respect to the actor's parameters; and the true mean return of fixed
evaluation episodes (the run's evaluation set, deterministic) with the actor moved along
the mean update (``-mean g_k``) by each of ``--steps``. With ``g_k = g + n_k``: ``|g|^2`` is
estimated without bias as ``|mean g_k|^2 - tr(cov)/K``, the noise per rollout as
``sqrt(tr(cov))``, and the ratio ``|g| / noise`` is the signal-to-noise of one update's
gradient; ``(noise / |g|)^2`` rollouts average to a gradient whose direction is right
to about one standard deviation. A config name refers to ``training/configs``::

    .venv/bin/python experiments/residual_gradient_snr.py ppo_residual_scaled_v1.yml \\
        ppo_residual_gsr_tuned_disturbance.yml ppo_v1_cubic.yml --batches 24
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "experiments"))


def gradient_batches(
    config: Path, seed: int, warmup: int, batches: int, steps: tuple[float, ...],
    eval_episodes: int,
) -> dict[str, Any]:  # fmt: skip
    """``batches`` surrogate gradients of ``config``'s PPO at its initial actor, and the
    true return along the mean update (:func:`directional_returns`)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.vec_env import VecNormalize

    from training.learning.train import (
        ActorFreeze,
        TrainSpec,
        make_env,
        read_env_config,
        zero_correction,
    )

    env_id, hp = read_env_config(config)
    spec = TrainSpec.from_hyperparams("ppo", hp, env_id=env_id)
    venv = make_env(spec, spec.n_envs, seed)
    if spec.normalize:
        venv = VecNormalize(venv, **spec.normalize)  # as train() builds it
    model = PPO(spec.policy, venv, seed=seed, device="cpu", verbose=0,
                **spec.algo_arguments(venv.action_space))  # fmt: skip
    if spec.residual is not None:
        zero_correction(model)
    actor = [
        (name, p)
        for name, p in model.policy.named_parameters()
        if not name.startswith(("value_net", "mlp_extractor.value_net")) and name != "log_std"
    ]
    grads: list[np.ndarray] = []

    class Probe(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.rollouts = 0

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            self.rollouts += 1
            if self.rollouts <= warmup:
                return
            data = next(self.model.rollout_buffer.get(batch_size=None))
            for _, p in actor:
                p.requires_grad_(True)
            _, log_prob, _ = self.model.policy.evaluate_actions(data.observations, data.actions)
            adv = data.advantages
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            g = torch.autograd.grad(-(adv * log_prob).mean(), [p for _, p in actor],
                                    allow_unused=True)  # fmt: skip
            grads.append(np.concatenate([
                (np.zeros(p.numel()) if gi is None else gi.detach().numpy().ravel())
                for (_, p), gi in zip(actor, g, strict=True)
            ]))  # fmt: skip
            for _, p in actor:  # frozen again before the update (the critic's only)
                p.requires_grad_(False)

    rollout = int(spec.algo_kwargs.get("n_steps", 2048)) * spec.n_envs
    total = (warmup + batches) * rollout
    # the actor frozen for the whole probe: only the critic learns, as in critic_warmup
    model.learn(total_timesteps=total, callback=CallbackList([ActorFreeze(2 * total), Probe()]))
    G = np.stack(grads)
    mean = G.mean(axis=0)
    along = directional_returns(model, spec, actor, -mean, steps, eval_episodes, seed)
    noise2 = float(np.sum(G.var(axis=0, ddof=1)))
    signal2 = max(float(mean @ mean) - noise2 / len(G), 0.0)
    half = len(G) // 2
    a, b = G[:half].mean(axis=0), G[half : 2 * half].mean(axis=0)
    cosine = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-30))
    snr = math.sqrt(signal2 / noise2) if noise2 > 0 else math.inf
    return {
        "config": config.name,
        "rollout_steps": rollout,
        "batches": len(G),
        "signal": math.sqrt(signal2),
        "noise_per_rollout": math.sqrt(noise2),
        "snr_per_rollout": snr,
        "rollouts_for_snr_1": math.inf if snr == 0 else 1.0 / snr**2,
        "cosine_of_two_halves": cosine,
        "return_along_update": along,
    }


def directional_returns(
    model: Any, spec: Any, actor: list, direction: np.ndarray, steps: tuple[float, ...],
    episodes: int, seed: int,
) -> dict[str, float]:  # fmt: skip
    """The true (deterministic, undiscounted) mean return of ``episodes`` fixed episodes
    with the actor's parameters moved by ``t * direction / |direction|`` for each ``t`` of
    ``steps`` (0 included): whether the way PPO's update would go is up or down."""
    import torch
    from stable_baselines3.common.evaluation import evaluate_policy

    from training.learning.train import make_eval_env

    env = make_eval_env(spec, episodes, seed)
    if hasattr(env, "obs_rms"):  # the training run's statistics, frozen
        env.obs_rms = model.get_vec_normalize_env().obs_rms
    theta0 = [p.detach().clone() for _, p in actor]
    unit = direction / (np.linalg.norm(direction) + 1e-30)
    out: dict[str, float] = {}
    for t in sorted({0.0, *steps}):
        offset = 0
        with torch.no_grad():
            for (_, p), p0 in zip(actor, theta0, strict=True):
                n = p.numel()
                delta = torch.as_tensor(unit[offset : offset + n].reshape(p.shape), dtype=p.dtype)
                p.copy_(p0 + t * delta)
                offset += n
        rewards, _ = evaluate_policy(model, env, n_eval_episodes=episodes, deterministic=True,
                                     return_episode_rewards=True)  # fmt: skip
        out[f"{t:g}"] = float(np.mean(rewards))
    with torch.no_grad():
        for (_, p), p0 in zip(actor, theta0, strict=True):
            p.copy_(p0)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("configs", nargs="+", type=Path)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--warmup", type=int, default=10, help="rollouts before the first gradient")
    p.add_argument("--batches", type=int, default=24)
    p.add_argument(
        "--steps",
        default="-0.1,-0.03,-0.01,0.01,0.03,0.1",
        help="distances (parameter norm) along the mean update at which the return is measured",
    )
    p.add_argument("--eval-episodes", type=int, default=32)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    try:
        steps = tuple(float(x) for x in args.steps.split(","))
    except ValueError:
        raise SystemExit(f"--steps: expected comma-separated numbers, got {args.steps!r}") from None
    if args.batches < 4:
        raise SystemExit("--batches: at least 4 (two halves of two)")
    import residual_gsr_tuned

    # the gsr_tuned residual config's base exists once registered
    residual_gsr_tuned.register("disturbance", 5.0)
    rows = []
    for config in args.configs:
        path = config if config.is_file() else ROOT / "training/configs" / config
        if not path.is_file():
            raise SystemExit(f"{config}: no such config (here or in training/configs)")
        r = gradient_batches(path, args.seed, args.warmup, args.batches, steps,
                             args.eval_episodes)  # fmt: skip
        rows.append(r)
        print(f"{r['config']}: |g| {r['signal']:.3g}, noise per rollout "
              f"{r['noise_per_rollout']:.3g} ({r['rollout_steps']} steps), SNR "
              f"{r['snr_per_rollout']:.3g}, rollouts for SNR 1: {r['rollouts_for_snr_1']:.3g}, "
              f"cosine of the two halves' means {r['cosine_of_two_halves']:.2f}; true return "
              "along the update: " + ", ".join(f"{t}: {v:.3f}" for t, v in
                                               r["return_along_update"].items()), flush=True)  # fmt: skip
    if args.json:
        from cmg_gym.io import write_json

        write_json(args.json, {"seed": args.seed, "warmup": args.warmup, "rows": rows})
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    raise SystemExit(main())
