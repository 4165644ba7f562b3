"""
Milliseconds per gradient update (batch 128, 64x64 frames, this CPU) and replay bytes per transition, in one run:

(a) ContrastiveTD3 + EncoderHerReplayBuffer (one shared encoder, CURL loss, encoder rewards);
(b) SB3 TD3 + HerReplayBuffer with MultiInputPolicy defaults (one NatureCNN per image key, per network);
(c) SB3 TD3 + HerReplayBuffer given our encoder architecture (separate copies for actor and critic, SB3's way);
plus (a) with bfloat16 convolutions (``precision="bfloat16"``) and (a) with the previous frame as a policy input
(``previous_frame=True``: three frames per sample through the encoder instead of two).

Usage: ``python benchmarks/bench_update.py [--updates 20] [--env PixelGoalReacher-v0]``. Last line: one JSON object.
"""

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import TD3, HerReplayBuffer

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3, GoalImageEncoder


def her_bytes_per_transition(buffer: HerReplayBuffer) -> float:
    """Bytes that SB3's HerReplayBuffer allocates per transition (all its numpy arrays over its capacity)."""
    arrays = [*buffer.observations.values(), *buffer.next_observations.values()]
    arrays += [buffer.actions, buffer.rewards, buffer.dones, buffer.timeouts, buffer.ep_start, buffer.ep_length]
    return sum(a.nbytes for a in arrays) / (buffer.buffer_size * buffer.n_envs)


def time_updates(model: TD3, updates: int, batch_size: int) -> float:
    """Time ``updates`` gradient steps of a model whose buffer is filled; returns ms per update."""
    start = time.perf_counter()
    model.train(gradient_steps=updates, batch_size=batch_size)
    return 1000 * (time.perf_counter() - start) / updates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="PixelGoalReacher-v0")
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--fill-steps", type=int, default=600)
    parser.add_argument("--buffer-size", type=int, default=20_000)
    parser.add_argument("--threads", type=int, default=th.get_num_threads())
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    def env(**kwargs: bool) -> gym.Env:
        return gym.make(args.env, image_size=64, **kwargs)

    common = dict(buffer_size=args.buffer_size, learning_starts=10**9, seed=0, device="cpu")
    her = dict(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=4))
    ours = ContrastiveTD3("MultiInputPolicy", env(), **common)
    ours_bf16 = ContrastiveTD3("MultiInputPolicy", env(), precision="bfloat16", **common)
    ours_previous = ContrastiveTD3("MultiInputPolicy", env(previous_frame=True), **common)
    sb3_default = TD3("MultiInputPolicy", env(), **common, **her)
    sb3_same_encoder = TD3(
        "MultiInputPolicy",
        env(),
        **common,
        **her,
        policy_kwargs=dict(features_extractor_class=GoalImageEncoder, net_arch=[256, 256]),
    )
    result = {"env": args.env, "batch_size": args.batch_size, "threads": th.get_num_threads()}
    models = dict(
        ours=ours,
        ours_bfloat16=ours_bf16,
        ours_previous_frame=ours_previous,
        sb3_default=sb3_default,
        sb3_same_encoder=sb3_same_encoder,
    )
    for model in models.values():
        model.learn(args.fill_steps)  # fill the buffer without training (learning_starts is never reached)
        model.train(gradient_steps=3, batch_size=args.batch_size)  # warm-up: allocations, first-call overheads
    # Two interleaved rounds, best of each: the first model timed on a cold machine ran 2x slow in one trial.
    timings: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(2):
        for name, model in models.items():
            timings[name].append(time_updates(model, args.updates, args.batch_size))
    for name, values in timings.items():
        result[f"ms_per_update_{name}"] = round(min(values), 1)
        print(name, [round(v, 1) for v in values], "ms/update", flush=True)
    frame_bytes = int(np.prod(ours.observation_space["observation"].shape))
    result["frame_bytes"] = frame_bytes
    result["bytes_per_transition_ours"] = round(ours.replay_buffer.bytes_per_transition, 1)
    result["bytes_per_transition_sb3"] = round(her_bytes_per_transition(sb3_default.replay_buffer), 1)
    result["ratio_update_ours_vs_same_encoder"] = round(
        result["ms_per_update_ours"] / result["ms_per_update_sb3_same_encoder"], 3
    )
    result["ratio_memory_sb3_vs_ours"] = round(result["bytes_per_transition_sb3"] / result["bytes_per_transition_ours"], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
