"""The update step's parts: a multi-tensor Polyak update, and one backward through several optimizers."""

import torch as th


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
