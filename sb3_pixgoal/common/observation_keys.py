"""The keys of a pixel goal env's observations, defined once for the envs, the encoder and the replay buffer."""

#: The image keys every pixel goal env emits; ``achieved_goal`` is the current frame, for HER relabelling only.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
#: The frame before ``observation``, in the observations of envs made with ``previous_frame=True``.
PREVIOUS_FRAME_KEY = "previous_observation"
#: The frames the policy sees: the current one and the goal.
POLICY_IMAGE_KEYS = ("observation", "desired_goal")
#: ... and, if the env provides it, the previous frame (velocities), between them.
POLICY_IMAGE_KEYS_WITH_PREVIOUS = ("observation", PREVIOUS_FRAME_KEY, "desired_goal")
