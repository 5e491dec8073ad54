"""Updates per second of a full SAC-family update step, three implementations side by side.

Contenders (same sizes: actor 56 -> 256 -> 256 -> 2*3, i.e. the augmented
state for history 6 on the 37-dim observation (37 + 6 * 3 + 1); two critics
(37 + 3) -> 256 -> 256 -> 1 on the belief; batch 256):

- ``bsac``: :class:`torchrl_teleop.objectives.BSACUpdater` on
  :class:`~torchrl_teleop.objectives.BSACLoss` (with the row mask on);
- ``torchrl_sac``: torchrl's stock ``SACLoss`` (ProbabilisticActor +
  ValueOperator, ``num_qvalue_nets=2``), one ``torch.optim.Adam`` over
  ``loss.parameters()`` and ``SoftUpdate`` - the standard usage;
- ``eager_sac``: a minimal hand-written PyTorch SAC (two separate
  ``nn.Sequential`` critics, plain Adam per network, critic step then actor
  step then alpha step, a Python loop for the target update).

Every update is the whole step: losses, backward, optimiser steps, target
update; the batch is resident (no sampling). Rounds interleave the
contenders so that a neighbour's load on a shared machine hits all of them
alike; the table reports total updates / total time and the ratios, with the
range of the per-round ratios.

Run:
    python benchmarks/update_throughput.py --seconds 5 --threads 2
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, NormalParamExtractor, TensorDictModule
from torch import nn

from torchrl.data import Bounded
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_teleop.modules import make_actor, make_critic, mlp
from torchrl_teleop.objectives import BSACLoss, BSACUpdater

OBS, X, ACT = 37, 56, 3


def _spec(device):
    return Bounded(-torch.ones(ACT, device=device), torch.ones(ACT, device=device), (ACT,), device=device)


# --------------------------------------------------------------- contenders
def make_bsac(batch, device, hidden, adam="auto", crossq=False):
    spec = _spec(device)
    loss = BSACLoss(make_actor("augmented", X, spec, hidden), make_critic(OBS, ACT, hidden, batch_norm=crossq),
                    crossq=crossq).to(device)
    # crossq: the recipe's optim.crossq=true optim.actor_every=3 optim.adam_beta1=0.5 update
    extra = {"actor_every": 3, "betas": (0.5, 0.999)} if crossq else {}
    updater = BSACUpdater(loss, lr=3e-4, tau=0.005, adam=adam, **extra)
    td = TensorDict(
        {
            "belief": torch.randn(batch, OBS),
            ("next", "belief"): torch.randn(batch, OBS),
            ("next", "decision_augmented"): torch.randn(batch, X),
            ("next", "decision_next_augmented"): torch.randn(batch, X),
            ("next", "applied_action"): torch.rand(batch, ACT) * 2 - 1,
            ("next", "applied_valid"): torch.rand(batch, 1) > 0.05,
            ("next", "reward"): torch.randn(batch, 1),
            ("next", "done"): torch.rand(batch, 1) > 0.99,
            ("next", "terminated"): torch.rand(batch, 1) > 0.99,
        },
        [batch],
        device=device,
    )
    def step():
        return updater.update(td)

    step.updater = updater
    return step


class _Critic(nn.Module):
    def __init__(self, hidden):
        super().__init__()
        self.net = mlp(OBS + ACT, 1, hidden)

    def forward(self, belief, action):
        return self.net(torch.cat([belief, action], -1))


def make_torchrl_sac(batch, device, hidden):
    spec = _spec(device)
    net = nn.Sequential(*mlp(X, 2 * ACT, hidden), NormalParamExtractor())
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=["augmented"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high},
        return_log_prob=True,
        default_interaction_type=InteractionType.RANDOM,
    )
    qvalue = ValueOperator(_Critic(hidden), in_keys=["belief", "action"])
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2").to(device)
    loss.make_value_estimator(gamma=0.99)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
    target = SoftUpdate(loss, tau=0.005)
    td = TensorDict(
        {
            "augmented": torch.randn(batch, X),
            "belief": torch.randn(batch, OBS),
            "action": torch.rand(batch, ACT) * 2 - 1,
            ("next", "augmented"): torch.randn(batch, X),
            ("next", "belief"): torch.randn(batch, OBS),
            ("next", "reward"): torch.randn(batch, 1),
            ("next", "done"): torch.rand(batch, 1) > 0.99,
            ("next", "terminated"): torch.rand(batch, 1) > 0.99,
        },
        [batch],
        device=device,
    )

    def step():
        out = loss(td)
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        optim.step()
        optim.zero_grad()
        target.step()
        return out

    return step


class _EagerActor(nn.Module):
    """A CleanRL-style tanh-Gaussian actor (log-std squashed into [-5, 2])."""

    def __init__(self, hidden):
        super().__init__()
        layers, d = [], X
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        self.trunk = nn.Sequential(*layers)
        self.mean = nn.Linear(hidden[-1], ACT)
        self.log_std = nn.Linear(hidden[-1], ACT)

    def forward(self, x):
        h = self.trunk(x)
        mean = self.mean(h)
        log_std = torch.tanh(self.log_std(h))
        log_std = -5 + 0.5 * (2 - -5) * (log_std + 1)
        std = log_std.exp()
        normal = torch.distributions.Normal(mean, std)
        u = normal.rsample()
        a = torch.tanh(u)
        log_prob = normal.log_prob(u) - torch.log(1 - a.pow(2) + 1e-6)
        return a, log_prob.sum(-1, keepdim=True)


def make_eager_sac(batch, device, hidden):
    actor = _EagerActor(hidden).to(device)
    q1, q2 = mlp(OBS + ACT, 1, hidden).to(device), mlp(OBS + ACT, 1, hidden).to(device)
    q1_t, q2_t = copy.deepcopy(q1), copy.deepcopy(q2)
    q_opt = torch.optim.Adam(list(q1.parameters()) + list(q2.parameters()), lr=3e-4)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=3e-4)
    log_alpha = torch.zeros(1, requires_grad=True, device=device)
    a_opt = torch.optim.Adam([log_alpha], lr=3e-4)
    target_entropy = -float(ACT)
    gamma, tau = 0.99, 0.005
    x, xn = torch.randn(batch, X, device=device), torch.randn(batch, X, device=device)
    b, bn = torch.randn(batch, OBS, device=device), torch.randn(batch, OBS, device=device)
    a = torch.rand(batch, ACT, device=device) * 2 - 1
    r = torch.randn(batch, 1, device=device)
    term = (torch.rand(batch, 1, device=device) > 0.99).float()
    pairs = list(zip(list(q1.parameters()) + list(q2.parameters()), list(q1_t.parameters()) + list(q2_t.parameters())))

    def step():
        alpha = log_alpha.exp().detach()
        with torch.no_grad():
            na, nlogp = actor(xn)
            nba = torch.cat([bn, na], -1)
            q_next = torch.min(q1_t(nba), q2_t(nba)) - alpha * nlogp
            y = r + gamma * (1 - term) * q_next
        ba = torch.cat([b, a], -1)
        q_loss = 0.5 * ((q1(ba) - y) ** 2).mean() + 0.5 * ((q2(ba) - y) ** 2).mean()
        q_opt.zero_grad()
        q_loss.backward()
        q_opt.step()

        pa, logp = actor(x)
        bpa = torch.cat([b, pa], -1)
        actor_loss = (alpha * logp - torch.min(q1(bpa), q2(bpa))).mean()
        actor_opt.zero_grad()
        actor_loss.backward()
        actor_opt.step()

        alpha_loss = (-log_alpha * (logp.detach() + target_entropy)).mean()
        a_opt.zero_grad()
        alpha_loss.backward()
        a_opt.step()

        with torch.no_grad():
            for p, tp in pairs:
                tp.mul_(1 - tau).add_(p, alpha=tau)
        return q_loss

    return step


def make_bsac_crossq(batch, device, hidden):
    return make_bsac(batch, device, hidden, crossq=True)


CONTENDERS = {"bsac": make_bsac, "torchrl_sac": make_torchrl_sac, "eager_sac": make_eager_sac,
              "bsac_crossq": make_bsac_crossq}


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def run(args) -> dict:
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)
    hidden = tuple(args.hidden)
    steps = {}
    for name in args.contenders:
        if name.startswith("bsac:"):
            steps[name] = make_bsac(args.batch, device, hidden, adam=name.split(":", 1)[1])
        else:
            steps[name] = CONTENDERS[name](args.batch, device, hidden)
    if args.compile:
        # Experimental: compile BSAC's loss math (forward + backward through
        # AOTAutograd); the optimiser step and target update stay eager. On a
        # 2-core CPU this measured no gain (the time is in the matmuls).
        for name in steps:
            if name.startswith("bsac"):
                loss = steps[name].updater.loss
                loss._losses = torch.compile(loss._losses, dynamic=False)
    for name, step in steps.items():  # warm-up: allocator, lazy init, optimiser state
        for _ in range(args.warmup):
            step()
        _sync(device)
    # Short slices, alternating order: neighbouring slices of all contenders
    # see the same machine load, so the per-round ratios are comparable even
    # when the absolute speed swings with other users' jobs.
    counts = {n: 0 for n in steps}
    times = {n: 0.0 for n in steps}
    per_round = {n: [] for n in steps}
    names = list(steps)
    rnd = 0
    while min(times.values()) < args.seconds:
        order = names if rnd % 2 == 0 else names[::-1]
        for name in order:
            step = steps[name]
            _sync(device)
            t0 = time.perf_counter()
            for _ in range(args.slice):
                step()
            _sync(device)
            dt = time.perf_counter() - t0
            counts[name] += args.slice
            times[name] += dt
            per_round[name].append(args.slice / dt)
        rnd += 1
    return {n: (counts[n] / times[n], per_round[n]) for n in steps}


def table(results: dict, args) -> str:
    ref = "bsac" if "bsac" in results else next(iter(results))
    n_rounds = len(next(iter(results.values()))[1])
    lines = [
        f"batch {args.batch}, hidden {tuple(args.hidden)}, {args.threads} threads, device {args.device}, "
        f">= {args.seconds:g} s per contender in {n_rounds} interleaved rounds of {args.slice} updates",
        "",
        f"| contender | updates/s | {ref} speed-up (total time) | {ref} speed-up (median of rounds) | rounds 10%-90% |",
        "| --- | ---: | ---: | ---: | --- |",
    ]
    ups_ref, rounds_ref = results[ref]
    for name, (ups, rounds) in results.items():
        ratios = sorted(a / b for a, b in zip(rounds_ref, rounds))
        q = lambda f: ratios[min(len(ratios) - 1, int(f * len(ratios)))]
        lines.append(
            f"| {name} | {ups:.1f} | {ups_ref / ups:.2f}x | {statistics.median(ratios):.2f}x | {q(0.1):.2f}x - {q(0.9):.2f}x |"
        )
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=5.0, help="timed seconds per contender (all rounds)")
    p.add_argument("--slice", type=int, default=5, help="updates per contender per interleaved round")
    p.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument(
        "--contenders",
        nargs="+",
        default=["bsac", "torchrl_sac", "eager_sac"],
        help="bsac, torchrl_sac, eager_sac, bsac_crossq (CrossQ's update: batch-normalised critics, no target, "
             "the actor every 3rd update), or bsac:<adam impl> (fused, foreach, for)",
    )
    p.add_argument("--compile", action="store_true", help="experimental: torch.compile BSAC's loss math")
    args = p.parse_args(argv)
    print(table(run(args), args))


if __name__ == "__main__":
    main()
