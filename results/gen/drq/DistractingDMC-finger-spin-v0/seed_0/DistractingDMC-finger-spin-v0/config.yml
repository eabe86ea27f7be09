!!python/object/apply:collections.OrderedDict
- - - actor_update_interval
    - 2
  - - batch_size
    - 32
  - - buffer_size
    - 100000
  - - ent_coef
    - auto_0.1
  - - env_kwargs
    - action_repeat: 2
      distraction: hard
      protocol: paper
      size: 64
      videos: train
  - - eval_conditions
    - clean: 5
      dcs_hard: 5
      train: 10
  - - eval_env_kwargs
    - videos: test
  - - eval_freq
    - 5000
  - - gamma
    - 0.99
  - - gradient_steps
    - 1
  - - learning_rate
    - 0.0005
  - - learning_starts
    - 1000
  - - n_eval_episodes
    - 10
  - - n_q_augs
    - 2
  - - n_target_augs
    - 2
  - - n_timesteps
    - 250000
  - - policy
    - CnnPolicy
  - - policy_kwargs
    - encoder_kwargs:
        precision: bf16
      features_dim: 50
      net_arch:
      - 1024
      - 1024
      use_sde: false
  - - target_update_interval
    - 2
  - - tau
    - 0.01
  - - train_freq
    - 1
