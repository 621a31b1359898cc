"""CleanRL-style PPO on ``Follower-v0``'s vector env, with Gymnasium's vector wrappers.

    python examples/cleanrl_ppo_vector.py                            # smoke run
    python examples/cleanrl_ppo_vector.py --total-timesteps 1000000

Install: ``pip install -e ".[rl]"`` (torch; nothing of CleanRL's is imported).

One file, as CleanRL writes them (``ppo_continuous_action.py``): the
followers' learner of ``formation_env/Follower-v0`` (``robot_2``; the other
follower on RH-LF) in ``--num-envs`` copies on the batched simulator,
``gymnasium.make_vec(..., vectorization_mode="vector_entry_point",
autoreset_mode=AutoresetMode.NEXT_STEP)``, under Gymnasium's own vector
wrappers (``RecordEpisodeStatistics``, ``ClipAction``,
``NormalizeObservation``, ``NormalizeReward``, clipping by
``TransformObservation`` / ``TransformReward``), which take next-step
autoreset only. Next-step autoreset is handled in the loss and in GAE:

* the step after an episode's end is a reset step (its action is ignored,
  its reward 0): it is left out of the loss;
* an episode cut by its time limit (``truncated``, every episode here) is
  bootstrapped from the value of its last observation, which next-step
  autoreset returns as the observation of that step; only ``terminated``
  (a contact, with ``terminate_on_contact``) stops the bootstrap.

Then both followers of ``paper`` (seed 0) are driven by the policy's mean
action through ``formation_env.parallel_env``, the observations normalized
by the trained (frozen) ``NormalizeObservation``, and the example prints
``J`` (minus the sum of the followers' rewards, the paper's cost (9) with
``R = 0``) before and after training, beside RH-LF's, then ``RESULT {json}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass, field

import gymnasium
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers import vector as wrappers
from torch import nn
from torch.distributions import Normal

import formation_env

ENV_OPTIONS = {"normalize_actions": True, "observation_bound": 5.0}
"""Actions in ``Box(-1, 1)`` (the Gaussian policy's), a finite observation Box."""


@dataclass
class Args:
    """The command line: each field is an option (``--total-timesteps``, ...)."""

    seed: int = field(default=0, metadata={"help": "seed of the envs, torch, numpy"})
    total_timesteps: int = field(
        default=8192, metadata={"help": "env steps in all (default: a smoke run)"}
    )
    scenario: str = field(default="random", metadata={"help": "training scenario"})
    num_envs: int = field(default=32, metadata={"help": "copies of the formation"})
    num_steps: int = field(default=128, metadata={"help": "steps per copy per rollout"})
    learning_rate: float = field(default=3e-4, metadata={"help": "Adam, annealed to 0"})
    gamma: float = field(default=0.99, metadata={"help": "discount"})
    gae_lambda: float = field(default=0.95, metadata={"help": "GAE lambda"})
    num_minibatches: int = field(default=4, metadata={"help": "minibatches per epoch"})
    update_epochs: int = field(default=10, metadata={"help": "epochs per rollout"})
    clip_coef: float = field(default=0.2, metadata={"help": "PPO clip"})
    ent_coef: float = field(default=0.0, metadata={"help": "entropy coefficient"})
    vf_coef: float = field(default=0.5, metadata={"help": "value loss coefficient"})
    max_grad_norm: float = field(default=0.5, metadata={"help": "gradient clip"})


def parse_args() -> Args:
    """``Args`` from the command line (the fields, ``_`` spelled ``-``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in dataclasses.fields(Args):
        parser.add_argument(
            "--" + f.name.replace("_", "-"),
            type=type(f.default),
            default=f.default,
            help=f"{f.metadata['help']} (default {f.default})",
        )
    args = Args(**vars(parser.parse_args()))
    for name in ("total_timesteps", "num_envs", "num_steps", "num_minibatches"):
        if getattr(args, name) <= 0:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    return args


def clip10(value: np.ndarray) -> np.ndarray:
    """CleanRL's clip of normalized observations and rewards to ``[-10, 10]``."""
    return np.clip(value, -10.0, 10.0)


def make_envs(
    args: Args,
) -> tuple[gymnasium.vector.VectorEnv, wrappers.NormalizeObservation]:
    """The training envs and their ``NormalizeObservation``.

    ``Follower-v0``'s vector env with next-step autoreset, under Gymnasium's
    vector wrappers as CleanRL's ``ppo_continuous_action.py`` stacks them.
    """
    envs = gymnasium.make_vec(
        "formation_env/Follower-v0",
        num_envs=args.num_envs,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.NEXT_STEP,
        scenario=args.scenario,
        **ENV_OPTIONS,
    )
    envs = wrappers.RecordEpisodeStatistics(envs)  # raw returns, -J of robot_2
    envs = wrappers.ClipAction(envs)
    envs = normalize = wrappers.NormalizeObservation(envs)
    envs = wrappers.TransformObservation(envs, clip10)
    envs = wrappers.NormalizeReward(envs, gamma=args.gamma)
    return wrappers.TransformReward(envs, clip10), normalize


def layer(inputs: int, outputs: int, std: float = np.sqrt(2)) -> nn.Linear:
    """A linear layer with CleanRL's orthogonal initialization."""
    linear = nn.Linear(inputs, outputs)
    nn.init.orthogonal_(linear.weight, std)
    nn.init.constant_(linear.bias, 0.0)
    return linear


class Agent(nn.Module):
    """CleanRL's continuous-action actor-critic: two 64-unit tanh MLPs."""

    def __init__(self, observations: int, actions: int) -> None:
        super().__init__()
        self.critic = nn.Sequential(
            layer(observations, 64),
            nn.Tanh(),
            layer(64, 64),
            nn.Tanh(),
            layer(64, 1, 1.0),
        )
        self.actor_mean = nn.Sequential(
            layer(observations, 64),
            nn.Tanh(),
            layer(64, 64),
            nn.Tanh(),
            layer(64, actions, 0.01),
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, actions))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """The critic's value of observations ``(..., obs)``."""
        return self.critic(obs).squeeze(-1)

    def act(
        self, obs: torch.Tensor, action: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """An action (sampled unless given), its log-probability, entropy, value."""
        mean = self.actor_mean(obs)
        dist = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = dist.sample()
        return (
            action,
            dist.log_prob(action).sum(-1),
            dist.entropy().sum(-1),
            self.value(obs),
        )


def paper_cost(agent: Agent, normalize: wrappers.NormalizeObservation) -> float:
    """``J`` of both followers of ``paper`` (seed 0) driven by the mean action."""
    env = formation_env.parallel_env("paper", **ENV_OPTIONS)
    observations, _ = env.reset(seed=0)
    cost = 0.0
    while env.agents:
        stacked = np.stack([observations[a] for a in env.agents])
        obs = clip10(normalize.observations(stacked))
        with torch.no_grad():
            mean = agent.actor_mean(torch.as_tensor(obs, dtype=torch.float32))
        actions = np.clip(mean.numpy(), -1.0, 1.0)
        observations, rewards, _, _, _ = env.step(
            dict(zip(env.agents, actions, strict=True))
        )
        cost -= sum(float(r) for r in rewards.values())
    return cost


def rhlf_paper_cost() -> float:
    """``J`` of both followers of ``paper`` (seed 0) under the RH-LF law (14)/(23)."""
    env = formation_env.parallel_env("paper")
    observations, _ = env.reset(seed=0)
    cost = 0.0
    while env.agents:
        actions = {
            a: formation_env.rhlf_feedback(o).action for a, o in observations.items()
        }
        observations, rewards, _, _, _ = env.step(actions)
        cost -= sum(float(r) for r in rewards.values())
    return cost


def main() -> None:
    """Train, then print J on paper before and after."""
    args = parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    envs, normalize = make_envs(args)
    n, steps = args.num_envs, args.num_steps
    obs_size = int(np.prod(envs.single_observation_space.shape))
    act_size = int(np.prod(envs.single_action_space.shape))
    agent = Agent(obs_size, act_size)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    batch_size = n * steps
    minibatch = max(1, batch_size // args.num_minibatches)
    iterations = max(1, args.total_timesteps // batch_size)

    obs_buf = torch.zeros((steps, n, obs_size))
    act_buf = torch.zeros((steps, n, act_size))
    logp_buf, rew_buf, val_buf = (torch.zeros((steps, n)) for _ in range(3))
    term_buf, end_buf, valid_buf = (torch.zeros((steps, n)) for _ in range(3))

    normalize.update_running_mean = False
    j_before = paper_cost(agent, normalize)  # the untrained policy
    normalize.update_running_mean = True
    returns: list[float] = []
    start = time.perf_counter()
    next_obs = torch.as_tensor(envs.reset(seed=args.seed)[0], dtype=torch.float32)
    restarting = torch.zeros(n)  # the copies whose next step is a reset step
    for iteration in range(iterations):
        for group in optimizer.param_groups:
            group["lr"] = args.learning_rate * (1.0 - iteration / iterations)
        for t in range(steps):
            obs_buf[t], valid_buf[t] = next_obs, 1.0 - restarting
            with torch.no_grad():
                action, logp, _, value = agent.act(next_obs)
            act_buf[t], logp_buf[t], val_buf[t] = action, logp, value
            obs, reward, terminated, truncated, infos = envs.step(action.numpy())
            rew_buf[t] = torch.as_tensor(reward, dtype=torch.float32)
            term_buf[t] = torch.as_tensor(terminated, dtype=torch.float32)
            restarting = torch.as_tensor(terminated | truncated, dtype=torch.float32)
            end_buf[t] = restarting
            next_obs = torch.as_tensor(obs, dtype=torch.float32)
            if "episode" in infos:
                returns += infos["episode"]["r"][infos["_episode"]].tolist()

        with torch.no_grad():  # GAE over next-step autoreset (see the docstring)
            next_value = agent.value(next_obs)
            advantages = torch.zeros((steps, n))
            last = torch.zeros(n)
            for t in reversed(range(steps)):
                following = next_value if t == steps - 1 else val_buf[t + 1]
                delta = rew_buf[t] + args.gamma * following * (1 - term_buf[t])
                delta -= val_buf[t]
                last = delta + args.gamma * args.gae_lambda * (1 - end_buf[t]) * last
                advantages[t] = last
            targets = advantages + val_buf

        valid = valid_buf.reshape(-1).bool()
        b_obs, b_act = (
            obs_buf.reshape(-1, obs_size)[valid],
            act_buf.reshape(-1, act_size)[valid],
        )
        b_logp, b_adv = logp_buf.reshape(-1)[valid], advantages.reshape(-1)[valid]
        b_target = targets.reshape(-1)[valid]
        for _ in range(args.update_epochs):
            order = torch.as_tensor(rng.permutation(b_obs.shape[0]))
            for first in range(0, b_obs.shape[0], minibatch):
                mb = order[first : first + minibatch]
                _, logp, entropy, value = agent.act(b_obs[mb], b_act[mb])
                ratio = (logp - b_logp[mb]).exp()
                adv = b_adv[mb]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                clipped = ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
                policy_loss = torch.max(-adv * ratio, -adv * clipped).mean()
                value_loss = 0.5 * ((value - b_target[mb]) ** 2).mean()
                loss = (
                    policy_loss
                    + args.vf_coef * value_loss
                    - args.ent_coef * entropy.mean()
                )
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()
    seconds = time.perf_counter() - start

    normalize.update_running_mean = False
    result = {
        "client": "CleanRL-style PPO",
        "version": f"torch {torch.__version__}, gymnasium {gymnasium.__version__}",
        "timesteps": iterations * batch_size,
        "train_scenario": args.scenario,
        "seed": args.seed,
        "train_seconds": round(seconds, 1),
        "episodes": len(returns),
        "return_first": round(float(np.mean(returns[:n])), 4) if returns else None,
        "return_last": round(float(np.mean(returns[-n:])), 4) if returns else None,
        "J_total_before": round(j_before, 4),
        "J_total": round(paper_cost(agent, normalize), 4),
        "J_total_rhlf": round(rhlf_paper_cost(), 4),
    }
    print(
        f"CleanRL-style PPO: {result['timesteps']} steps on {args.scenario} in "
        f"{seconds:.1f} s ({len(returns)} episodes, mean return of the first "
        f"{n} {result['return_first']}, of the last {n} {result['return_last']}); "
        f"J on paper (both followers): {result['J_total_before']:.3f} before, "
        f"{result['J_total']:.3f} after (RH-LF: {result['J_total_rhlf']:.3f})"
    )
    print("RESULT " + json.dumps(result))
    envs.close()


if __name__ == "__main__":
    main()
