"""Small helpers of the algorithm and the baselines: a multi-tensor Polyak update, and the id an env was made from."""

import torch as th
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv


@th.no_grad()
def foreach_polyak_update(params: list[th.Tensor], target_params: list[th.Tensor], tau: float) -> None:
    """
    SB3's ``polyak_update`` (``target = (1 - tau) * target + tau * param``) in two multi-tensor kernels instead of two
    per tensor: the same arithmetic, bitwise, with far fewer kernel launches on a GPU.

    :param params: Parameters to follow.
    :param target_params: Their targets, updated in place.
    :param tau: Soft update coefficient, in [0, 1].
    """
    if len(params) != len(target_params):
        raise ValueError(f"{len(params)} parameters for {len(target_params)} targets.")
    th._foreach_mul_(target_params, 1 - tau)
    th._foreach_add_(target_params, params, alpha=tau)


def env_id_of(env: GymEnv) -> str | None:
    """
    :param env: An env or a VecEnv.
    :return: The registered id it was made from (of its first env for a VecEnv), or None.
    """
    spec = env.get_attr("spec", indices=[0])[0] if isinstance(env, VecEnv) else getattr(env, "spec", None)
    return None if spec is None else spec.id


def step_optimizers(loss: th.Tensor, optimizers: list[th.optim.Optimizer]) -> None:
    """
    One gradient step of several optimizers on one loss: zero every gradient, one backward, step each.

    :param loss: The loss to minimise.
    :param optimizers: The optimizers it steps, each over its own parameters.
    """
    for optimizer in optimizers:
        optimizer.zero_grad()
    loss.backward()
    for optimizer in optimizers:
        optimizer.step()
