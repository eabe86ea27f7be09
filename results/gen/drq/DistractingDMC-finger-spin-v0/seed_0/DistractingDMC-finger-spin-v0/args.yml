!!python/object/apply:collections.OrderedDict
- - - algo
    - drq
  - - conf_file
    - null
  - - device
    - auto
  - - env
    - DistractingDMC-finger-spin-v0
  - - env_kwargs
    - action_repeat: 2
      distraction: hard
      protocol: paper
      size: 64
      videos: train
  - - eval_env_kwargs
    - null
  - - eval_episodes
    - 10
  - - eval_freq
    - 5000
  - - gym_packages
    - []
  - - hyperparams
    - batch_size: 32
      eval_conditions:
        clean: 5
        dcs_hard: 5
        train: 10
      policy_kwargs:
        encoder_kwargs:
          precision: bf16
        features_dim: 50
        net_arch:
        - 1024
        - 1024
        use_sde: false
  - - log_folder
    - /work/genlogs/seed_0
  - - log_interval
    - 10
  - - max_total_trials
    - null
  - - n_eval_envs
    - 1
  - - n_evaluations
    - null
  - - n_jobs
    - 1
  - - n_startup_trials
    - 10
  - - n_timesteps
    - 25000
  - - n_trials
    - 500
  - - no_optim_plots
    - false
  - - num_threads
    - 2
  - - optimization_log_path
    - null
  - - optimize_hyperparameters
    - false
  - - progress
    - false
  - - pruner
    - median
  - - sampler
    - tpe
  - - save_freq
    - 2500
  - - save_replay_buffer
    - false
  - - seed
    - 0
  - - storage
    - null
  - - study_name
    - null
  - - tensorboard_log
    - ''
  - - track
    - false
  - - trained_agent
    - ''
  - - trial_id
    - null
  - - truncate_last_trajectory
    - true
  - - uuid
    - false
  - - vec_env
    - dummy
  - - verbose
    - 1
  - - wandb_entity
    - null
  - - wandb_group
    - null
  - - wandb_project_name
    - sb3
  - - wandb_tags
    - []
