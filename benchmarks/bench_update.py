"""
Milliseconds per gradient update (batch 128, 64x64 frames, this CPU) and replay bytes per transition, in one run:

(a) ContrastiveTD3 + EncoderHerReplayBuffer with its defaults (one shared encoder trained by the critic loss, encoder
    rewards), in float32 and with bfloat16 convolutions (the encoder's ``precision="bfloat16"``); the faster of the two
    is reported as the fastest precision;
(b) SB3 TD3 + HerReplayBuffer with MultiInputPolicy defaults (one NatureCNN per image key, per network);
(c) SB3 TD3 + HerReplayBuffer given our encoder architecture (separate copies for actor and critic, SB3's way).

For (a) in float32 it also reports where an update's time goes (wall time per phase, each call counted in the
outermost phase it runs in: the reward labelling inside ``sample`` counts as sampling), the FLOPs of one update
(``torch.utils.flop_counter``) and the fraction of this machine's peak they reach, the peak being measured in the
same run by a matmul and a convolution microbenchmark, and the CPU model with its ``amx`` / ``avx512_bf16`` flags.

Each model's wall ms and CPU ms (user + system) per update; ``--allocator`` picks whether freed memory is reused (as
in training) or returned to the kernel (glibc's default). With ``--compile MODE`` it also times (a)'s encoder, one
forward and backward pass over a batch's current and goal frames, eager and under ``torch.compile(mode=MODE)``.

Usage: ``python benchmarks/bench_update.py [--updates 20] [--threads 2] [--rounds R] [--env PixelGoalReacher-v0]
[--allocator reuse|glibc-default] [--compile max-autotune-no-cudagraphs]``.
Last line: one JSON object.
"""

import argparse
import contextlib
import copy
import json
import os
import resource
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3 import TD3, HerReplayBuffer
from torch.utils.flop_counter import FlopCounterMode

import sb3_pixgoal  # noqa: F401
import sb3_pixgoal.contrastive_td3.contrastive_td3 as contrastive_td3_module
from sb3_pixgoal import ContrastiveTD3, GoalImageEncoder
from sb3_pixgoal.training.allocator import reuse_freed_memory


def her_bytes_per_transition(buffer: HerReplayBuffer) -> float:
    """Bytes that SB3's HerReplayBuffer allocates per transition (all its numpy arrays over its capacity)."""
    arrays = [*buffer.observations.values(), *buffer.next_observations.values()]
    arrays += [buffer.actions, buffer.rewards, buffer.dones, buffer.timeouts, buffer.ep_start, buffer.ep_length]
    return sum(a.nbytes for a in arrays) / (buffer.buffer_size * buffer.n_envs)


def time_updates(model: TD3, updates: int, batch_size: int) -> tuple[float, float]:
    """
    Time ``updates`` gradient steps of a model whose buffer is filled.

    :return: Wall ms and CPU ms (user + system, all threads) per update; CPU time is what other jobs on the machine
        do not inflate.
    """
    start, cpu_start = time.perf_counter(), process_cpu_seconds()
    model.train(gradient_steps=updates, batch_size=batch_size)
    return 1000 * (time.perf_counter() - start) / updates, 1000 * (process_cpu_seconds() - cpu_start) / updates


def process_cpu_seconds() -> float:
    """User + system CPU seconds of this process; the system part is mostly page faults of fresh memory."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def cpu_info() -> dict[str, Any]:
    """The CPU model and the flags that decide whether bfloat16 has native support (Linux /proc/cpuinfo)."""
    model, flags = "unknown", set()
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as cpuinfo:
        for line in cpuinfo:
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    return {
        "cpu_model": model,
        "cpu_amx": any(flag.startswith("amx") for flag in flags),
        "cpu_avx512_bf16": "avx512_bf16" in flags,
        "cpu_avx512f": "avx512f" in flags,
    }


def best_gflops(fn: Callable[[], Any], flops: float, repeats: int = 10) -> float:
    """GFLOP/s of the fastest of ``repeats`` calls of ``fn`` (after one warm-up call)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return flops / best / 1e9


def peak_gflops() -> dict[str, float]:
    """This machine's float32 peak as seen by torch: a 2048^3 matmul and a dense 3x3 convolution (64 -> 64 channels)."""
    a, b = th.randn(2048, 2048), th.randn(2048, 2048)
    images = th.randn(64, 64, 32, 32).contiguous(memory_format=th.channels_last)
    weight = th.randn(64, 64, 3, 3)
    with th.no_grad():
        matmul = best_gflops(lambda: a @ b, 2 * 2048**3)
        conv = best_gflops(lambda: F.conv2d(images, weight, padding=1), 2 * 64 * 32 * 32 * 64 * 64 * 9)
    return {"peak_gflops_matmul": round(matmul, 1), "peak_gflops_conv": round(conv, 1)}


def flops_per_update(model: ContrastiveTD3, batch_size: int) -> float:
    """FLOPs of one update, forward and backward, averaged over two (the actor steps every ``policy_delay``)."""
    updates = 2 * model.policy_delay
    with FlopCounterMode(display=False) as counter:
        model.train(gradient_steps=updates, batch_size=batch_size)
    return counter.get_total_flops() / updates


class PhaseTimer:
    """Wall time per named phase; a call made inside another timed call counts in the outer one only."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self._active = False

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            if self._active:
                return fn(*args, **kwargs)
            self._active = True
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - start
                self._active = False

        return timed


@contextlib.contextmanager
def patched(obj: Any, name: str, value: Any) -> Iterator[None]:
    """Set ``obj.name`` to ``value`` for the duration of the block."""
    had_own = name in vars(obj)
    old = vars(obj)[name] if had_own else None
    setattr(obj, name, value)
    try:
        yield
    finally:
        if had_own:
            setattr(obj, name, old)
        else:
            delattr(obj, name)


def encoder_pass_ms(encoder: th.nn.Module, batch_size: int, rounds: int, compile_mode: str) -> dict[str, float]:
    """
    Milliseconds of one forward and backward pass of the pixel encoder over ``2 * batch_size`` canvases (the current
    and goal frames of a batch), eager and under ``torch.compile``, interleaved rounds, best of each.
    """
    encoder = copy.deepcopy(encoder)
    pad = encoder.augmentation_pad
    channels, height, width = encoder.image_shape
    shape = (2 * batch_size, channels, height + 2 * pad, width + 2 * pad)
    canvases = th.randint(0, 256, shape, dtype=th.uint8).contiguous(memory_format=th.channels_last)
    compiled = th.compile(encoder, mode=compile_mode)

    def step(module: th.nn.Module) -> None:
        module(canvases).sum().backward()

    start = time.perf_counter()
    step(compiled)
    compile_seconds = time.perf_counter() - start
    timings: dict[str, list[float]] = {"eager": [], "compiled": []}
    for _ in range(rounds):
        for name, module in (("eager", encoder), ("compiled", compiled)):
            step(module)
            start = time.perf_counter()
            for _ in range(5):
                step(module)
            timings[name].append(1000 * (time.perf_counter() - start) / 5)
    eager, fast = min(timings["eager"]), min(timings["compiled"])
    return {
        "ms_encoder_pass_eager": round(eager, 1),
        "ms_encoder_pass_compiled": round(fast, 1),
        "ratio_encoder_pass_compiled_vs_eager": round(fast / eager, 3),
        "compile_seconds": round(compile_seconds, 1),
    }


def phase_breakdown(model: ContrastiveTD3, updates: int, batch_size: int) -> dict[str, float]:
    """Milliseconds per update spent in each phase of ContrastiveTD3.train, by wrapping the calls it makes."""
    timer = PhaseTimer()
    policy = model.policy
    optimizers = [model.actor.optimizer, model.critic.optimizer, policy.encoder.optimizer, policy.curl_head.optimizer]
    with contextlib.ExitStack() as stack:
        enter = stack.enter_context
        enter(patched(model.replay_buffer, "sample", timer.wrap("sample_and_reward", model.replay_buffer.sample)))
        enter(patched(policy.encoder, "translate", timer.wrap("augmentation", policy.encoder.translate)))
        for encoder in (policy.encoder.pixel_encoder, policy.encoder_target.pixel_encoder):
            enter(patched(encoder, "forward", timer.wrap("encoder_forward", encoder.forward)))
        enter(patched(th.Tensor, "backward", timer.wrap("backward", th.Tensor.backward)))
        enter(patched(policy.curl_head, "loss", timer.wrap("contrastive_loss", policy.curl_head.loss)))
        duplicates = timer.wrap("contrastive_loss", contrastive_td3_module.duplicate_frames)
        enter(patched(contrastive_td3_module, "duplicate_frames", duplicates))
        for optimizer in optimizers:
            enter(patched(optimizer, "step", timer.wrap("optimizers", optimizer.step)))
            enter(patched(optimizer, "zero_grad", timer.wrap("optimizers", optimizer.zero_grad)))
        polyak = timer.wrap("target_updates", contrastive_td3_module.foreach_polyak_update)
        enter(patched(contrastive_td3_module, "foreach_polyak_update", polyak))
        start = time.perf_counter()
        model.train(gradient_steps=updates, batch_size=batch_size)
        total = time.perf_counter() - start
    phases = {name: 1000 * seconds / updates for name, seconds in timer.seconds.items()}
    phases["other (heads, TD target, losses)"] = 1000 * total / updates - sum(phases.values())
    phases["total"] = 1000 * total / updates
    return {name: round(ms, 1) for name, ms in phases.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="PixelGoalReacher-v0")
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--fill-steps", type=int, default=600)
    parser.add_argument("--buffer-size", type=int, default=20_000)
    parser.add_argument("--threads", type=int, default=th.get_num_threads())
    parser.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds; each figure is the best")
    parser.add_argument(
        "--compile",
        default=None,
        metavar="MODE",
        help="also time (a)'s encoder pass eager and under torch.compile(mode=MODE), e.g. max-autotune-no-cudagraphs",
    )
    parser.add_argument(
        "--allocator",
        choices=["reuse", "glibc-default"],
        default="reuse",
        help="reuse: freed memory stays in the heap, as in training (sb3_pixgoal.training.allocator); glibc-default: "
        "blocks above glibc's mmap threshold are unmapped when freed and fault in again. Applies to every model.",
    )
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    reused = reuse_freed_memory() if args.allocator == "reuse" else False

    def env() -> gym.Env:
        return gym.make(args.env, image_size=64)

    common = dict(buffer_size=args.buffer_size, learning_starts=10**9, seed=0, device="cpu")
    her = dict(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=4))
    ours = ContrastiveTD3("MultiInputPolicy", env(), **common)
    ours_bf16 = ContrastiveTD3(
        "MultiInputPolicy", env(), policy_kwargs=dict(features_extractor_kwargs=dict(precision="bfloat16")), **common
    )
    sb3_default = TD3("MultiInputPolicy", env(), **common, **her)
    sb3_same_encoder = TD3(
        "MultiInputPolicy",
        env(),
        **common,
        **her,
        policy_kwargs=dict(features_extractor_class=GoalImageEncoder, net_arch=[256, 256]),
    )
    result: dict[str, Any] = {"env": args.env, "batch_size": args.batch_size, "threads": th.get_num_threads()}
    result.update(cpu_info())
    result["torch"] = th.__version__
    result["allocator"] = "reuse" if reused else "glibc-default"
    # (a) and (c) back to back in each round, so that the load of other jobs on the machine hits both alike.
    models = dict(
        ours=ours,
        sb3_same_encoder=sb3_same_encoder,
        ours_bfloat16=ours_bf16,
        sb3_default=sb3_default,
    )
    for model in models.values():
        model.learn(args.fill_steps)  # fill the buffer without training (learning_starts is never reached)
        model.train(gradient_steps=3, batch_size=args.batch_size)  # warm-up: allocations, first-call overheads
    # Interleaved rounds, best of each (peaks and phases too): other jobs on the machine slow some rounds down
    # several-fold, and the first model timed on a cold machine ran 2x slow in one trial.
    timings: dict[str, list[float]] = {name: [] for name in models}
    cpu_timings: dict[str, list[float]] = {name: [] for name in models}
    breakdowns, peaks = [], []
    for _ in range(args.rounds):
        for name, model in models.items():
            wall_ms, cpu_ms = time_updates(model, args.updates, args.batch_size)
            timings[name].append(wall_ms)
            cpu_timings[name].append(cpu_ms)
        breakdowns.append(phase_breakdown(ours, args.updates, args.batch_size))
        peaks.append(peak_gflops())
    for name, values in timings.items():
        result[f"ms_per_update_{name}"] = round(min(values), 1)
        result[f"cpu_ms_per_update_{name}"] = round(min(cpu_timings[name]), 1)
        print(name, [round(v, 1) for v in values], "ms/update", flush=True)
    precisions = {"float32": result["ms_per_update_ours"], "bfloat16": result["ms_per_update_ours_bfloat16"]}
    result["fastest_precision"] = min(precisions, key=precisions.__getitem__)
    result["ms_per_update_ours_fastest"] = precisions[result["fastest_precision"]]

    breakdown = min(breakdowns, key=lambda phases: phases["total"])
    print("phases of (a), ms per update, fastest round:", breakdown, flush=True)
    result["phases_ms_ours"] = breakdown
    result["gflop_per_update_ours"] = round(flops_per_update(ours, args.batch_size) / 1e9, 2)
    result.update({key: max(peak[key] for peak in peaks) for key in peaks[0]})
    result["gflops_ours"] = round(result["gflop_per_update_ours"] / (result["ms_per_update_ours"] / 1000), 1)
    peak = max(result["peak_gflops_matmul"], result["peak_gflops_conv"])
    result["fraction_of_peak_ours"] = round(result["gflops_ours"] / peak, 3)

    frame_bytes = int(np.prod(ours.observation_space["observation"].shape))
    result["frame_bytes"] = frame_bytes
    result["bytes_per_transition_ours"] = round(ours.replay_buffer.bytes_per_transition, 1)
    result["bytes_per_transition_sb3"] = round(her_bytes_per_transition(sb3_default.replay_buffer), 1)
    result["ratio_update_ours_vs_same_encoder"] = round(
        result["ms_per_update_ours"] / result["ms_per_update_sb3_same_encoder"], 3
    )
    ratios = [a / c for a, c in zip(timings["ours"], timings["sb3_same_encoder"], strict=True)]
    result["ratio_update_ours_vs_same_encoder_per_round"] = [round(ratio, 3) for ratio in ratios]
    result["ratio_update_ours_fastest_vs_same_encoder"] = round(
        result["ms_per_update_ours_fastest"] / result["ms_per_update_sb3_same_encoder"], 3
    )
    result["ratio_memory_sb3_vs_ours"] = round(result["bytes_per_transition_sb3"] / result["bytes_per_transition_ours"], 2)
    if args.compile is not None:
        result["compile_mode"] = args.compile
        result.update(encoder_pass_ms(ours.policy.encoder.pixel_encoder, args.batch_size, args.rounds, args.compile))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
