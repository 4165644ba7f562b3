# rl-zoo-style hyperparameters of ContrastiveTD3, one entry per registered task (the generic PixelGoalDMC-v0 has none).
# Run with the launcher (rl-zoo3's own CLI cannot name a plugin algorithm):
#   python -m sb3_pixgoal.zoo train --env PixelGoalReacher-v0
# Class-valued entries use the zoo's string convention (evaluated by rl_zoo3's exp_manager).
PixelGoalReacher-v0: &pixgoal-defaults
  # 15k gradient updates after the 1000 warm-up steps
  n_timesteps: 31000
  policy: 'MultiInputPolicy'
  buffer_size: 100000
  learning_starts: 1000
  # The data rate: one gradient update (gradient_steps) every train_freq agent steps. An update costs far more than an
  # agent step. Over 3 seeds, two agent steps per update first reached 0.9 (last three evaluations) after 11.5k, 8.5k
  # and 12.5k updates, against 14.0k, 15.0k and 19.0k at one and 8.7k, 10.7k and 9.7k at four; between two and four
  # the data do not choose (docs/benchmarks.md, "Agent steps per update").
  train_freq: 2
  gradient_steps: 1
  batch_size: 128
  learning_rate: 0.001
  gamma: 0.95
  tau: 0.01
  encoder_tau: 0.05
  # The policy's options (ContrastiveTD3Policy): the encoder's random-translation margin, in its kwargs
  policy_kwargs: "dict(features_extractor_kwargs=dict(augmentation_pad=2))"
  # Critic only: no contrastive loss, so the encoder, and the momentum encoder that labels the rewards, follow the
  # critic alone; the config reacher's main table measured. At equal updates the two routings do not separate on
  # reacher (3 seeds, ranges over seeds: 0.70, 0.65-0.75, against 0.77, 0.71-0.84, for critic+contrastive at 12k
  # updates; 0.85, 0.79-0.97, against 0.87, 0.84-0.89, at 15k; docs/ablations.md, "Gradient routing"). FetchReach
  # ships it too, point_mass keeps critic+contrastive below.
  encoder_gradients: 'critic'
  # The mean squared pre-tanh output of the actor in its loss, x 0.001: it holds the actor off its bounds while the
  # critic has no signal, where a seed's actor could otherwise stay at one constant action (docs/contrastive_td3.md,
  # "Dead seeds").
  pre_tanh_coef: 0.001
  replay_buffer_class: "__import__('sb3_pixgoal').EncoderHerReplayBuffer"
  # cosine_sqrt_dense, not the paper's cosine_dense: it does not flatten out at the goal (docs/benchmarks.md,
  # "Reward functions")
  replay_buffer_kwargs: "dict(reward_fn='cosine_sqrt_dense', n_sampled_goal=4, goal_selection_strategy='future')"
  normalize: False
  # Env constructor kwargs (the envs' defaults, spelled out so -params env_kwargs:"dict(...)" has a template)
  env_kwargs:
    image_size: 64
    episode_length: 50
    action_repeat: 10
  # rl-zoo3 logs is_success only for gym-robotics / panda envs: ask for it (monitor csv, rollout/success_rate)
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  # True-state success rate on the development set: 100 seeded (start, goal) pairs, each with its own goal
  # (eval/success_rate; docs/evaluation.md). The test set is kept for published figures (sb3-pixgoal eval --eval-set test).
  callback:
    - sb3_pixgoal.zoo.GoalSuccessZooCallback:
        eval_freq: 5000
        eval_set: dev
        n_pairs: 100

PixelGoalPointMass-v0:
  <<: *pixgoal-defaults
  n_timesteps: 21000
  # Measured at one update per agent step.
  train_freq: 1
  gradient_steps: 1
  # Critic+contrastive: critic only did not separate from it at equal updates here (3 seeds at 15k on the base
  # config, 2 at 20k with n_sampled_goal=4; docs/ablations.md, "Gradient routing").
  encoder_gradients: 'critic+contrastive'
  # shared_translation: one translation offset for the current and goal frames: independent ones blur their relative
  # position by up to 4 px, about the success radius (docs/ablations.md, "Components of the shipped configs").
  # predict_with_target_actor: act (and explore) with TD3's Polyak-averaged actor: the online actor's misses are whole
  # goals that come and go between evaluations (docs/ablations.md, "Components of the shipped configs").
  policy_kwargs: "dict(features_extractor_kwargs=dict(augmentation_pad=2, shared_translation=True), predict_with_target_actor=True)"
  # Measured without the pre-tanh penalty.
  pre_tanh_coef: 0.0
  # HER relabels 8 of 9 sampled goals with future ones (4 of 5 above): more resting states near a wall get the success
  # reward they earn. 0.92 [0.89, 0.94] on seeds 4-8, as 4 of 5 on the same seeds, 0.92 [0.90, 0.94] (95% CIs)
  # (docs/ablations.md, "Components of the shipped configs").
  replay_buffer_kwargs: "dict(reward_fn='cosine_sqrt_dense', n_sampled_goal=8, goal_selection_strategy='future')"

PixelGoalFetchReach-v0:
  <<: *pixgoal-defaults
  # 10k gradient updates after the 1000 warm-up steps, the budget measured: no FetchReach run went past 10k, and
  # its online reward dropped off after 5k (docs/ablations.md, "The drop-off and its fix").
  n_timesteps: 11000
  # Measured at one update per agent step.
  train_freq: 1
  gradient_steps: 1
  # Critic only: 1.00 (range over three seeds 1.00-1.00) to 10k updates, against 0.90 (range 0.81-0.96) for
  # critic+contrastive to the same 10k (docs/ablations.md, "Gradient routing").
  encoder_gradients: 'critic'
  # Its online reward sharpens after the policy is good and success then falls (docs/ablations.md, "The drop-off and
  # its fix"): the reward encoder is frozen where the online reward's mean success peaks.
  policy_kwargs: "dict(features_extractor_kwargs=dict(augmentation_pad=2), freeze_reward_encoder_at=5000)"
  # Measured without the pre-tanh penalty.
  pre_tanh_coef: 0.0
  # One native FetchReach step is already 20 physics substeps (0.04 s) and may move the gripper 5 cm.
  env_kwargs:
    image_size: 64
    episode_length: 50
    action_repeat: 1

# RoboYoga pose copying (docs/envs.md, "Pose copying"): reacher's config on the benchmark's frames, action repeat and
# 500-step episodes, at LEXA's data rate, scored on the benchmark's 12 held-out goals from two development-set starts
# each (eval/success_rate; success_by_goal in evaluations.jsonl). At 25k updates (126k agent steps), the
# final policies score 0.03 on walker's test starts (range over 3 seeds 0.02-0.05) and 0.00 on quadruped's (range
# over 2 seeds 0.00-0.01), against LEXA's 0.73 and 0.56; with the benchmark's success as the reward (1 seed each), walker scores 0.07
# (0.12 with its dense form) and quadruped 0.02 (docs/benchmarks.md, "Pose copying").
# n_timesteps: those 25k updates after the 1000 warm-up steps.
PixelGoalWalkerPose-v0: &pose-defaults
  <<: *pixgoal-defaults
  n_timesteps: 126000
  # The data rate: one gradient update (gradient_steps) every train_freq agent steps, LEXA's (orybkin/lexa,
  # train_every 5).
  train_freq: 5
  gradient_steps: 1
  env_kwargs:
    image_size: 64
    episode_length: 500
    action_repeat: 2
  callback:
    - sb3_pixgoal.zoo.GoalSuccessZooCallback:
        # agent steps: every 5000 updates
        eval_freq: 25000
        eval_set: dev
        protocol: benchmark
        n_starts: 2

PixelGoalQuadrupedPose-v0:
  <<: *pose-defaults
