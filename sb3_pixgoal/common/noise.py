"""Exploration noise whose scale decays over training, as DrQ-v2 decays its std from 1.0 to 0.1 (``linear(1.0,0.1,T)``)."""

import numpy as np
from stable_baselines3.common.noise import NormalActionNoise


class LinearNormalActionNoise(NormalActionNoise):
    """
    Gaussian action noise whose std goes linearly from ``sigma`` to ``final_sigma`` over ``decay_steps`` calls (one
    call per env step with one env), then stays at ``final_sigma``. Its call count is pickled with the model, so a
    resumed run goes on where it stopped.

    :param mean: Mean of the noise.
    :param sigma: Std at the first call.
    :param final_sigma: Std from call ``decay_steps`` on.
    :param decay_steps: Calls over which the std decays, at least 1.
    :param dtype: Type of the noise.
    """

    def __init__(
        self, mean: np.ndarray, sigma: np.ndarray, final_sigma: np.ndarray, decay_steps: int, dtype: type = np.float32
    ) -> None:
        super().__init__(mean, sigma, dtype)
        if decay_steps < 1:
            raise ValueError(f"decay_steps={decay_steps} must be >= 1.")
        self._initial_sigma = np.asarray(sigma, np.float64)
        self._final_sigma = np.asarray(final_sigma, np.float64)
        self.decay_steps = int(decay_steps)
        self.n_calls = 0

    @property
    def sigma(self) -> np.ndarray:
        """:return: The std of the next call."""
        fraction = min(self.n_calls / self.decay_steps, 1.0)
        return self._initial_sigma + fraction * (self._final_sigma - self._initial_sigma)

    def __call__(self) -> np.ndarray:
        self._sigma = self.sigma
        self.n_calls += 1
        return super().__call__()

    def __repr__(self) -> str:
        return (
            f"LinearNormalActionNoise(mu={self._mu}, sigma={self._initial_sigma}, final_sigma={self._final_sigma}, "
            f"decay_steps={self.decay_steps})"
        )
