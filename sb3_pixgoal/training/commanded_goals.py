"""
Commanded goals from the replay buffer: after the warm-up, each training episode is given a state the agent has
reached, as LEXA commands its training goals from its replay buffer (``training_goals: batch``), instead of the
task's random initialisations, which the body may never reach.
"""

from stable_baselines3.common.callbacks import BaseCallback

from sb3_pixgoal.training.curriculum import GoalPoolWrapper


class ReplayGoalsCallback(BaseCallback):
    """
    Every ``refresh_freq`` env steps after ``learning_starts``, draw ``pool_size`` reached states uniformly from the
    replay buffer (its ``sample_achieved_states``) and make them the goal pool of every training env, which must be
    wrapped in :class:`~sb3_pixgoal.training.curriculum.GoalPoolWrapper` (with ``pool_ratio=1.0``, every episode is
    then commanded from the pool).

    :param pool_size: Reached states per refresh.
    :param refresh_freq: Env steps between refreshes (an episode's length draws each episode's goal afresh).
    :param verbose: 1 prints each refresh.
    """

    def __init__(self, pool_size: int = 1024, refresh_freq: int = 500, verbose: int = 0) -> None:
        super().__init__(verbose)
        if pool_size < 1 or refresh_freq < 1:
            raise ValueError(f"pool_size={pool_size} and refresh_freq={refresh_freq} must be >= 1.")
        self.pool_size = pool_size
        self.refresh_freq = refresh_freq

    def _init_callback(self) -> None:
        if not hasattr(self.model.replay_buffer, "sample_achieved_states"):
            raise TypeError(
                "ReplayGoalsCallback needs a buffer of the package (EncoderHerReplayBuffer or StateHerReplayBuffer): "
                f"{type(self.model.replay_buffer).__name__} has no sample_achieved_states."
            )
        if not self.training_env.has_attr("set_goal_pool"):
            raise TypeError(f"Wrap the training env in {GoalPoolWrapper.__name__} to command its goals.")

    def _on_step(self) -> bool:
        if self.n_calls % self.refresh_freq == 0 and self.model.num_timesteps > self.model.learning_starts:
            states = self.model.replay_buffer.sample_achieved_states(self.pool_size)
            self.training_env.env_method("set_goal_pool", states)
            if self.verbose:
                print(f"Commanded goals: {len(states)} reached states from the replay buffer")
        return True
