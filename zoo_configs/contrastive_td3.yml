# rl-zoo-style hyperparameters of ContrastiveTD3, one entry per registered env.
# Class-valued entries use the zoo's string convention (evaluated by rl_zoo3's exp_manager).
PixelGoalReacher-v0: &pixgoal-defaults
  n_timesteps: 21000
  policy: 'MultiInputPolicy'
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 128
  learning_rate: 0.001
  gamma: 0.95
  tau: 0.01
  encoder_tau: 0.05
  augmentation_pad: 2
  encoder_gradients: 'critic+contrastive'
  replay_buffer_class: "__import__('sb3_pixgoal').EncoderHerReplayBuffer"
  replay_buffer_kwargs: "dict(reward_fn='cosine_dense', n_sampled_goal=4, goal_selection_strategy='future')"
  normalize: False

PixelGoalPointMass-v0:
  <<: *pixgoal-defaults

PixelGoalFetchReach-v0:
  <<: *pixgoal-defaults
