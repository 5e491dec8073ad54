"""Do several seeds in one process pay? The cost of one BSAC update per seed when N seeds'
networks are stacked (one batched matmul per layer for all seeds, one fused Adam step),
against one seed alone and against BSACUpdater, measured interleaved in one process.

    python benchmarks/stacked_seeds.py                      # N = 1, 2, 3, 4 at 1 thread
    python benchmarks/stacked_seeds.py --threads 1 2 --rounds 7 --json /tmp/stacked.json

The stacked update is BSAC's (Eq. 24-25 with the tanh-Gaussian actor, twin critics, the
temperature), written on plain tensors with a leading seed dimension: each seed has its
own batch (drawn here at random: the cost does not depend on the values), its own actor,
critics, targets and temperature. Stacking changes the shape of the work, not its amount:
it pays only if one (N, B, d) x (N, d, h) matmul runs faster than N (B, d) x (d, h) ones.
The table gives the time per seed-update; ``vs N=1`` below 1.0 is the saving.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import torch

from torchrl_teleop.files import cpu_model

B, H, DX, DB, A = 256, 256, 62, 37, 3  # c-6: x_t is 62 wide, the belief 37, 3 joints


def _layer(n, d_in, d_out, g):
    bound = 1.0 / math.sqrt(d_in)
    w = (torch.rand(n, d_in, d_out, generator=g) * 2 - 1) * bound
    b = (torch.rand(n, 1, d_out, generator=g) * 2 - 1) * bound
    return [w.requires_grad_(), b.requires_grad_()]


class Stacked:
    """N seeds' actor, twin critics, targets, temperatures and Adam moments, stacked."""

    def __init__(self, n: int, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        self.n = n
        self.actor = _layer(n, DX, H, g) + _layer(n, H, H, g) + _layer(n, H, 2 * A, g)
        self.critic = _layer(2 * n, DB + A, H, g) + _layer(2 * n, H, H, g) + _layer(2 * n, H, 1, g)
        self.target = [p.detach().clone() for p in self.critic]
        self.log_alpha = torch.zeros(n, 1, requires_grad=True)
        self.params = self.actor + self.critic + [self.log_alpha]
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]
        self.steps = [torch.tensor(0.0) for _ in self.params]

    @staticmethod
    def _mlp(ps, h):
        for k in range(0, len(ps), 2):
            h = torch.baddbmm(ps[k + 1], h, ps[k])
            if k < len(ps) - 2:
                h = torch.relu(h)
        return h

    def _pi(self, x):
        out = self._mlp(self.actor, x)
        loc, log_std = out[..., :A], out[..., A:].clamp(-5.0, 2.0)
        eps = torch.randn_like(loc)
        u = loc + log_std.exp() * eps
        log_prob = (-0.5 * eps * eps - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2 * (math.log(2) - u - torch.nn.functional.softplus(-2 * u))).sum(-1)
        return torch.tanh(u), log_prob

    def _q(self, ps, b, a):
        h = torch.cat([b, a], -1)  # (N, B, d): each seed's own rows, to both of its critics
        h = h.unsqueeze(1).expand(self.n, 2, h.shape[1], h.shape[2]).reshape(2 * self.n, h.shape[1], h.shape[2])
        return self._mlp(ps, h).reshape(self.n, 2, -1)

    def update(self, batch):
        x, nx, b, nb, act, r = batch
        alpha = self.log_alpha.detach().exp()  # (N, 1)
        with torch.no_grad():
            na, nlp = self._pi(nx)
            y = r + 0.99 * (self._q(self.target, nb, na).amin(1) - alpha * nlp)
        loss_q = 0.5 * (self._q(self.critic, b, act) - y.unsqueeze(1)).square().sum(1).mean(-1).sum()
        a_new, lp = self._pi(x)
        loss_pi = (alpha * lp - self._q([p.detach() for p in self.critic], b, a_new).amin(1)).mean(-1).sum()
        loss_alpha = (-self.log_alpha * (lp.detach() + A)).mean(-1).sum()
        for p in self.params:
            p.grad = None
        (loss_q + loss_pi + loss_alpha).backward()
        torch._fused_adam_(self.params, [p.grad for p in self.params], self.m, self.v, [], self.steps, amsgrad=False,
                           lr=3e-4, beta1=0.9, beta2=0.999, weight_decay=0.0, eps=1e-8, maximize=False,
                           grad_scale=None, found_inf=None)
        with torch.no_grad():
            torch._foreach_lerp_(self.target, self.critic, 0.005)


def _batch(n, g):
    def r(*s):
        return torch.randn(*s, generator=g)
    return r(n, B, DX), r(n, B, DX), r(n, B, DB), r(n, B, DB), torch.rand(n, B, A, generator=g) * 2 - 1, r(n, B)


def _updater():
    """BSACUpdater on the same shapes (the library's own update, one seed)."""
    from tensordict import TensorDict
    from torchrl.data import Bounded

    from torchrl_teleop.modules import make_actor, make_critic
    from torchrl_teleop.objectives import BSACLoss, BSACUpdater, bsac_keys

    spec = Bounded(-torch.ones(A), torch.ones(A), (A,))
    loss = BSACLoss(make_actor("augmented", DX, spec, hidden=(H, H)), make_critic(DB, A, hidden=(H, H)), action_spec=spec)
    loss.set_keys(**bsac_keys("bsac"))
    upd = BSACUpdater(loss)
    td = TensorDict({("next", "decision_augmented"): torch.randn(B, DX), ("next", "decision_next_augmented"): torch.randn(B, DX),
                     "belief": torch.randn(B, DB), ("next", "belief"): torch.randn(B, DB),
                     ("next", "applied_action"): spec.rand((B,)), ("next", "applied_valid"): torch.ones(B, 1, dtype=torch.bool),
                     ("next", "reward"): torch.randn(B, 1), ("next", "done"): torch.zeros(B, 1, dtype=torch.bool),
                     ("next", "terminated"): torch.zeros(B, 1, dtype=torch.bool)}, [B])
    return lambda: upd.update(td)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4], help="the stack sizes N")
    p.add_argument("--threads", nargs="+", type=int, default=[1], help="torch threads")
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds (the median is reported)")
    p.add_argument("--updates", type=int, default=120, help="seed-updates per timing")
    p.add_argument("--json", default=None, help="also write the results here")
    args = p.parse_args(argv)
    if any(n < 1 for n in args.seeds) or args.rounds < 1 or args.updates < 1:
        raise ValueError("--seeds, --rounds and --updates must be >= 1")
    load_before = os.getloadavg()
    out = {"cpu": cpu_model(), "cores": os.cpu_count(), "load_before": load_before, "batch": B, "hidden": H,
           "per_seed_update_ms": {}}
    g = torch.Generator().manual_seed(0)
    for threads in args.threads:
        torch.set_num_threads(threads)
        stacks = {n: Stacked(n) for n in args.seeds}
        batches = {n: _batch(n, g) for n in args.seeds}
        ref = _updater()
        for n in args.seeds:  # warm up
            for _ in range(5):
                stacks[n].update(batches[n])
        for _ in range(5):
            ref()
        times = {n: [] for n in args.seeds}
        times["BSACUpdater"] = []
        for _ in range(args.rounds):
            for n in args.seeds:
                k = max(1, args.updates // n)
                t = time.perf_counter()
                for _ in range(k):
                    stacks[n].update(batches[n])
                times[n].append((time.perf_counter() - t) / (k * n))
            t = time.perf_counter()
            for _ in range(args.updates):
                ref()
            times["BSACUpdater"].append((time.perf_counter() - t) / args.updates)
        med = {str(k): statistics.median(v) * 1e3 for k, v in times.items()}
        out["per_seed_update_ms"][str(threads)] = med
    out["load_after"] = os.getloadavg()
    print(f"CPU: {out['cpu']} ({out['cores']} cores); load average {load_before[0]:.2f} before, "
          f"{out['load_after'][0]:.2f} after; batch {B}, 2x{H} nets")
    print(f"{'threads':>7}  {'stack':>12}  {'ms per seed-update':>18}  {'vs N=1':>6}")
    for threads, med in out["per_seed_update_ms"].items():
        base = med[str(args.seeds[0])] if args.seeds[0] == 1 else None
        for k, v in med.items():
            label = f"N={k}" if k != "BSACUpdater" else k
            ratio = f"{v / base:6.2f}" if base else "     -"
            print(f"{threads:>7}  {label:>12}  {v:18.2f}  {ratio}")
    if args.json:
        from torchrl_teleop.files import atomic_write_json

        atomic_write_json(out, args.json)
    return out


if __name__ == "__main__":
    main()
