"""The keys of a pixel goal env's observations, defined once for the envs, the encoder and the replay buffer."""

#: The image keys every pixel goal env emits; ``achieved_goal`` is the current frame, for HER relabelling only.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
#: The frames the policy sees: the current one and the goal.
POLICY_IMAGE_KEYS = ("observation", "desired_goal")
