"""The choices and checks of ContrastiveTD3's own arguments."""

# The losses that train the encoder: the critic's always, CURL's contrastive loss too with "critic+contrastive". The
# paper's Figure 6 routes through the actor loss (no gain here) are experiments/actor_routes.py's ActorRoutedTD3.
ENCODER_GRADIENTS = ("critic", "critic+contrastive")
# Gaussian exploration noise when none is given, as in SB3's TD3 examples and rl-zoo3's TD3 configs.
DEFAULT_NOISE_STD = 0.1


def check_encoder_gradients(encoder_gradients: str) -> None:
    """
    :param encoder_gradients: The losses that train the encoder.
    :raises ValueError: If it is not one of ``ENCODER_GRADIENTS``.
    """
    if encoder_gradients not in ENCODER_GRADIENTS:
        raise ValueError(
            f"encoder_gradients={encoder_gradients!r}; choose one of {ENCODER_GRADIENTS} (the actor-loss routes are "
            "experiments/actor_routes.py's ActorRoutedTD3)."
        )


def check_reward_encoder(reward_encoder: str | None, freeze_reward_encoder_at: int | None) -> None:
    """
    :param reward_encoder: The file of a frozen pretrained reward encoder, or None.
    :param freeze_reward_encoder_at: The update at which the online reward freezes, or None.
    :raises ValueError: If the update is below 1, or both are given.
    """
    if freeze_reward_encoder_at is not None and freeze_reward_encoder_at < 1:
        raise ValueError(
            f"freeze_reward_encoder_at={freeze_reward_encoder_at}: give a number of updates >= 1, "
            "or None for online rewards throughout."
        )
    if freeze_reward_encoder_at is not None and reward_encoder is not None:
        raise ValueError(
            "freeze_reward_encoder_at freezes the online reward encoder, but reward_encoder= loads a frozen one "
            "already: pass only one of them."
        )


def check_arguments(batch_size: int, pre_tanh_coef: float, encoder_gradients: str) -> None:
    """
    :raises ValueError: At the first argument of ContrastiveTD3 that it cannot train with (see its docstring).
    """
    if batch_size < 1:
        raise ValueError(f"batch_size={batch_size}: a gradient step needs a batch of at least 1 transition.")
    if pre_tanh_coef < 0:
        raise ValueError(f"pre_tanh_coef={pre_tanh_coef} must be >= 0 (0 turns the penalty off).")
    check_encoder_gradients(encoder_gradients)
