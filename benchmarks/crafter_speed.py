"""Crafter speed, success and L1, side by side in one run, on one Q-network and one set of inputs.

    python benchmarks/crafter_speed.py                     # batch 4096, one torch thread
    python benchmarks/crafter_speed.py --batch 1024 --baseline-samples 32
    python benchmarks/crafter_speed.py --malloc default        # glibc's thresholds (the runners keep freed memory)
    python benchmarks/crafter_speed.py --foreign --foreign-agents 1   # + autograd on a foreign module (teams/)

Compares, on a random 96-64-64-11 ReLU network and random inputs in [-1, 1] with a
random target action other than the clean argmax (all actions legal):

* ours: JSMA with a fixed theta (eager and ``torch.compile``-fused pair search),
  d-JSMA, it-FGSM, on the whole batch at once; d-JSMA with its thetas one after the other
  and all at once (``DynamicJSMA(wave=...)``) on ``--wave-batch`` inputs, a grid cell's
  size; and d-JSMA / it-FGSM query-only (on
  SPSA / ZOO finite-difference estimates, ``attacks.access.QueryOracle``), with the
  queries per sample;
* torchattacks' ``JSMA`` (pairwise, increasing only, loops over samples) on the first
  ``--baseline-samples`` inputs (it is slow; ours are also reported on that subset),
  and ART's ``SaliencyMapMethod`` (single features, target gradient only, batched).

Every JSMA gets the same L0 budget (``--max-features``: ours ``max_l0``, theirs
``gamma``), the same theta and the same [-1, 1] range.

The baselines need ``make bench`` (or ``pip install -c constraints.txt
adversarial-robustness-toolbox`` and ``pip install --no-deps torchattacks``); a missing
one is reported and skipped. Also printed: the FLOP ideal of one JSMA iteration
(the Jacobian's multiply-adds at this machine's measured matmul speed) and the
fraction of it that our JSMA reaches per sample-iteration.
"""

from __future__ import annotations

import argparse
import time

import torch

from torchrl_marl_attack.attacks import JSMA, DynamicJSMA, ItFGSM, stateless_q
from torchrl_marl_attack.attacks.access import QueryOracle
from torchrl_marl_attack.attacks.crafters import legal_argmax
from torchrl_marl_attack.utils import keep_freed_memory


def make_problem(batch: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(96, 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(),
                              torch.nn.Linear(64, 11)).eval()
    for p in net.parameters():
        p.requires_grad_(False)
    x = torch.rand(batch, 96, generator=g) * 2 - 1
    with torch.no_grad():
        clean = net(x).argmax(-1)
    target = (clean + torch.randint(1, 11, (batch,), generator=g)) % 11  # never the clean choice
    return net, x, target


def report(name, seconds, n, x0, x_adv, target, net, iterations=None, queries=None):
    with torch.no_grad():
        success = legal_argmax(net(x_adv), None) == target
    l1 = (x_adv - x0).abs().sum(-1)
    row = {"method": name, "samples": n, "us_per_sample": 1e6 * seconds / n, "success": success.float().mean().item(),
           "mean_l1": l1.mean().item(), "mean_l1_success": l1[success].mean().item() if success.any() else float("nan")}
    if iterations is not None:
        row["sample_iterations"] = int(iterations.sum())
        row["us_per_sample_iteration"] = 1e6 * seconds / max(1, int(iterations.sum()))
    if queries is not None:
        row["queries_per_sample"] = queries.float().mean().item()
    return row


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def matmul_gflops() -> float:
    a, b = torch.randn(4096, 64), torch.randn(64, 96)
    for _ in range(3):
        a @ b
    reps, start = 50, time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * 4096 * 64 * 96 * reps / (time.perf_counter() - start) / 1e9


def torchattacks_jsma(net, x, target, theta, max_features):
    import torchattacks

    # torchattacks wants inputs in [0, 1]: attack u = (x + 1) / 2 through m(u) = net(2u - 1), theta halved
    model = torch.nn.Sequential(_Affine(), net)
    attack = torchattacks.JSMA(model, theta=theta / 2, gamma=max_features / x.shape[-1])
    attack.set_mode_targeted_by_label(quiet=True)
    u = attack((x + 1) / 2, target)
    return 2 * u - 1


class _Affine(torch.nn.Module):
    def forward(self, u):
        return 2 * u - 1


def art_smm(net, x, target, theta, max_features):
    import numpy as np
    from art.attacks.evasion import SaliencyMapMethod
    from art.estimators.classification import PyTorchClassifier

    clf = PyTorchClassifier(model=net, loss=torch.nn.CrossEntropyLoss(), input_shape=(x.shape[-1],), nb_classes=11,
                            clip_values=(-1.0, 1.0), device_type="cpu")
    attack = SaliencyMapMethod(clf, theta=theta, gamma=max_features / x.shape[-1], batch_size=x.shape[0], verbose=False)
    onehot = np.eye(11, dtype=np.float32)[target.numpy()]
    return torch.from_numpy(attack.generate(x.numpy(), y=onehot)).float()


def foreign_rows(net, x, target, q_fn, budget, agents):
    """JSMA / d-JSMA on the same network seen as a foreign team (a TorchRL module), through autograd
    (:meth:`~torchrl_marl_attack.teams.TorchRLTeam.q_function`: the module runs on the battles' TensorDict with
    the victim's observation replaced, ``jacobian`` by two backward passes), against the analytic path;
    ``agents`` agents per battle (the module scores them all), the victim agent 0. Same inputs; the results
    are checked to agree."""
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule, TensorDictSequential

    from torchrl_marl_attack.teams import TorchRLTeam

    module = TensorDictSequential(TensorDictModule(net, in_keys=[("agents", "observation")],
                                                   out_keys=[("agents", "action_value")]))
    team = TorchRLTeam(module, n_agents=agents, n_actions=11)
    team._jacobian_net = None  # the autograd path, as for any module without an analytic Jacobian
    others = torch.rand(x.shape[0], agents, x.shape[1], generator=torch.Generator().manual_seed(1)) * 2 - 1
    others[:, 0] = x
    td = TensorDict({"agents": {"observation": others}}, [x.shape[0]])
    autograd_q = team.q_function(td, 0)
    rows = []
    for label, make in (("JSMA theta=0.9 (eager)", lambda: JSMA(theta=0.9, **budget)),
                        ("JSMA theta=0.9 (compiled)", lambda: JSMA(theta=0.9, compile=True, **budget)),
                        ("d-JSMA (eager)", lambda: DynamicJSMA(**budget)),
                        ("d-JSMA (compiled)", lambda: DynamicJSMA(compile=True, **budget))):
        results = {}
        for path, fn in (("analytic", q_fn), (f"autograd, foreign module, {agents} agent(s)", autograd_q)):
            crafter = make()
            crafter(x[:64], target[:64], fn)  # warm-up
            r, seconds = timed(lambda: crafter(x, target, fn))
            results[path] = r
            rows.append(report(f"ours {label}, {path}", seconds, x.shape[0], x, r.x, target, net, r.iterations))
        a, b = results.values()
        same = (a.success == b.success).float().mean().item()
        ratio = rows[-1]["us_per_sample_iteration"] / rows[-2]["us_per_sample_iteration"]
        print(f"{label}: autograd / analytic time per sample-iteration {ratio:.2f}x; they agree on success for "
              f"{same:.1%} of the inputs, max |x difference| {(a.x - b.x).abs().max().item():.2e}")
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--baseline-samples", type=int, default=64, help="inputs given to torchattacks (slow)")
    parser.add_argument("--art-samples", type=int, default=None, help="inputs given to ART (default: the batch)")
    parser.add_argument("--theta", type=float, default=0.9, help="the paper's largest fixed theta")
    parser.add_argument("--max-features", type=int, default=40,
                        help="L0 budget of every JSMA (ours: max_l0, torchattacks and ART: gamma = this / 96)")
    parser.add_argument("--max-iter", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--wave-batch", type=int, default=128,
                        help="d-JSMA with its thetas one at a time and at once, on this many inputs (a grid cell's "
                             "attacked victims per step are tens to hundreds)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ideal-rounds", type=int, default=5,
                        help="runs of compiled JSMA timed between two matmul-speed measurements (its ratio to the ideal)")
    parser.add_argument("--malloc", choices=("kept", "default"), default="kept",
                        help="kept: the process keeps freed memory, as the package's runners set it "
                             "(torchrl_marl_attack.utils.keep_freed_memory); default: glibc's own thresholds")
    parser.add_argument("--foreign", action="store_true",
                        help="also JSMA / d-JSMA through autograd on the network as a foreign TorchRL module")
    parser.add_argument("--foreign-agents", type=int, default=1, help="agents per battle of the foreign module")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    kept = keep_freed_memory() if args.malloc == "kept" else False
    net, x, target = make_problem(args.batch, args.seed)
    q_fn = stateless_q(net)(None)  # analytic Jacobian of the Sequential
    max_features = args.max_features
    sub = slice(0, min(args.baseline_samples, args.batch))
    art_n = min(args.art_samples or args.batch, args.batch)

    rows = []
    gflops = matmul_gflops()
    jac_flops = 2 * (11 * 64 * 64 + 11 * 64 * 96)  # the Jacobian's multiply-adds, per sample
    ideal_us = 1e6 * jac_flops / (gflops * 1e9)

    # warm-up (and the one-off torch.compile of JSMA's move) outside the timings
    budget = dict(max_iter=args.max_iter, max_l0=max_features)
    compiled = JSMA(theta=args.theta, compile=True, **budget)
    _, compile_s = timed(lambda: compiled(x[:256], target[:256], q_fn))
    JSMA(theta=args.theta, max_iter=2)(x[:64], target[:64], q_fn)

    ours = {
        f"ours JSMA theta={args.theta} (eager)": JSMA(theta=args.theta, **budget),
        f"ours JSMA theta={args.theta} (compiled)": compiled,
        "ours d-JSMA (compiled)": DynamicJSMA(compile=True, **budget),
        "ours it-FGSM eps=0.5": ItFGSM(epsilon=0.5, step_size=0.05),
    }
    for name, crafter in ours.items():
        r, seconds = timed(lambda: crafter(x, target, q_fn))
        rows.append(report(name, seconds, args.batch, x, r.x, target, net, r.iterations))
        rows.append(report(name + " [subset]", seconds * (sub.stop / args.batch), sub.stop, x[sub], r.x[sub],
                           target[sub], net, r.iterations[sub]))
    # d-JSMA's thetas one after the other or at once (DynamicJSMA wave), at a grid cell's batch size: the same
    # outcome; what changes is how many (larger) iterations it takes
    small = slice(0, min(args.wave_batch, args.batch))
    for label, wave in (("one theta at a time", 1), ("thetas at once", None)):
        crafter = DynamicJSMA(compile=True, wave=wave, **budget)
        r, seconds = timed(lambda: crafter(x[small], target[small], q_fn))
        rows.append(report(f"ours d-JSMA (compiled), {label} [batch {small.stop}]", seconds, small.stop, x[small],
                           r.x, target[small], net, r.iterations))
    # query-only: the same crafters on finite-difference estimates of the network's Jacobian (attacks.access)
    query_only = {
        "ours d-JSMA, queries (SPSA 32, reuse 8)": (DynamicJSMA(thetas=(0.5, 1.0, 2.0), **budget),
                                                    dict(estimator="spsa", directions=32, reuse=8)),
        "ours d-JSMA, queries (ZOO, reuse 8)": (DynamicJSMA(thetas=(0.5, 1.0, 2.0), **budget),
                                                dict(estimator="zoo", reuse=8)),
        "ours it-FGSM eps=0.5, queries (SPSA 32)": (ItFGSM(epsilon=0.5, step_size=0.05),
                                                    dict(estimator="spsa", directions=32)),
    }
    for name, (crafter, options) in query_only.items():
        oracle = QueryOracle(q_fn, n=args.batch, **options)
        r, seconds = timed(lambda: crafter(x, target, oracle))
        rows.append(report(name, seconds, args.batch, x, r.x, target, net, r.iterations, oracle.queries))
    if args.foreign:
        rows += foreign_rows(net, x, target, q_fn, budget, args.foreign_agents)
    for name, fn, n in (("torchattacks JSMA", torchattacks_jsma, sub.stop), ("ART SaliencyMapMethod", art_smm, art_n)):
        try:
            adv, seconds = timed(lambda: fn(net, x[:n], target[:n], args.theta, max_features))
        except ImportError as e:
            print(f"skipped {name}: {e} (run `make bench` to install the baselines)")
            continue
        label = name + (" [subset]" if n < args.batch else "")
        rows.append(report(label, seconds, n, x[:n], adv, target[:n], net))

    print(f"\nbatch {args.batch}, {args.threads} thread(s), theta {args.theta}, at most {max_features} features "
          f"changed (ours: at most {args.max_iter} iterations per attempt); torchattacks on the first {sub.stop} "
          f"inputs, ART on the first {art_n}; freed memory {'kept' if kept else 'glibc default'} (--malloc)")
    print(f"matmul speed {gflops:.1f} GFLOP/s -> FLOP ideal of one JSMA iteration {ideal_us:.2f} us/sample; "
          f"torch.compile of JSMA's move {compile_s:.1f} s (once)\n")
    print("| method | samples | us/sample | success | mean L1 | mean L1 (successes) | us/sample-iteration | "
          "queries/sample |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        it = f"{r['us_per_sample_iteration']:.1f}" if "us_per_sample_iteration" in r else "-"
        queries = f"{r['queries_per_sample']:.0f}" if "queries_per_sample" in r else "-"
        print(f"| {r['method']} | {r['samples']} | {r['us_per_sample']:.1f} | {r['success']:.1%} | {r['mean_l1']:.2f} "
              f"| {r['mean_l1_success']:.2f} | {it} | {queries} |")
    by = {r["method"]: r for r in rows}
    ours_sub = by.get(f"ours JSMA theta={args.theta} (compiled) [subset]")
    ours_full = by.get(f"ours JSMA theta={args.theta} (compiled)")
    print()
    for base in ("torchattacks JSMA", "ART SaliencyMapMethod"):
        row = by.get(base + " [subset]", by.get(base))
        if row is None:
            continue
        mine = ours_sub if row["samples"] == ours_sub["samples"] else ours_full
        print(f"our compiled JSMA is {row['us_per_sample'] / ours_full['us_per_sample']:.0f}x faster per sample "
              f"than {base} (on the same {row['samples']} inputs: success {mine['success']:.1%} vs "
              f"{row['success']:.1%}, mean L1 {mine['mean_l1']:.2f} vs {row['mean_l1']:.2f})")
    frac = ideal_us / ours_full["us_per_sample_iteration"]
    print(f"our compiled JSMA per sample-iteration: {ours_full['us_per_sample_iteration']:.1f} us = "
          f"{frac:.0%} of the FLOP ideal ({ideal_us:.2f} us)")
    # the same against the matmul speed measured right before and after each run: on a shared machine whose
    # speed drifts, one matmul figure at the start is not the speed the JSMA run saw
    ratios = []
    print(f"\ncompiled JSMA against its FLOP ideal, {args.ideal_rounds} rounds (matmul speed measured before and "
          "after each run):")
    for k in range(args.ideal_rounds):
        before = matmul_gflops()
        r, seconds = timed(lambda: compiled(x, target, q_fn))
        after = matmul_gflops()
        per_it = 1e6 * seconds / max(1, int(r.iterations.sum()))
        ideal = 1e6 * jac_flops / ((before + after) / 2 * 1e9)
        ratios.append(per_it / ideal)
        print(f"  round {k + 1}: {per_it:.2f} us per sample-iteration, matmul {before:.1f} / {after:.1f} GFLOP/s, "
              f"ideal {ideal:.2f} us: {per_it / ideal:.2f}x")
    if ratios:
        print(f"median: {sorted(ratios)[len(ratios) // 2]:.2f}x the FLOP ideal")
    return rows


if __name__ == "__main__":
    main()
