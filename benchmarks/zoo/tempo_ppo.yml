# rl-zoo3 hyperparameters: Tempo-Match Run 4 (adaptive global windows 60 walk / 45 jog / 30 run)
# on the CMU humanoid, with the paper's PPO settings where the zoo allows them.
#
#   python -m rl_zoo3.train --algo ppo --env sb3_tempo/CMUHumanoid-Run-v0 --gym-packages sb3_tempo \
#       -conf benchmarks/zoo/tempo_ppo.yml
#
# * env_wrapper: the zoo applies it inside make_vec_env (after Monitor), with these kwargs.
# * callback: the zoo builds callbacks without the env; ZooTempoCallback (a TempoCallback) takes
#   the model's env when learning starts and, when training ends, saves tempo.pt beside the
#   zoo's model (logs/ppo/<ENV>_<id>/tempo.pt next to <ENV>.zip), so that
#   `sb3-tempo evaluate --model logs/ppo/sb3_tempo-CMUHumanoid-Run-v0_1/sb3_tempo-CMUHumanoid-Run-v0.zip`
#   and `sb3-tempo render --model ...` find the discriminator and the motion.
# * n_steps 2048 (the paper's, as sb3-tempo train, examples/ and TempoPPO); PPO collects whole
#   rollouts, so 1e4 steps train 10,240.
# * Logs: the style reward is tempo/ep_style_reward_mean (per episode) and tempo/reward_mean
#   (per step); rollout/ep_rew_mean is the env's own reward here (the zoo's Monitor sits inside
#   the wrapper).
# * learning_rate: `--algo ppo` is SB3's PPO, with ONE learning rate for actor and critic;
#   the paper's separate rates (actor 2e-4, critic 1e-3) need sb3_tempo.TempoPPO (see the
#   examples/). 2e-4 is the paper's actor rate.
# * The zoo's EvalCallback (--eval-freq, default 25,000 > n_timesteps) and `rl_zoo3.enjoy` see the
#   env's own reward or the placeholders (the wrappers build no discriminator): use
#   `sb3-tempo evaluate --model <ENV>.zip` for the style reward, pose error and falls.
sb3_tempo/CMUHumanoid-Run-v0: &tempo_run4
  n_envs: 1
  n_timesteps: !!float 1e4
  policy: 'MlpPolicy'
  n_steps: 2048
  batch_size: 32
  n_epochs: 10
  clip_range: 0.2
  learning_rate: !!float 2e-4
  env_wrapper:
    - sb3_tempo.wrapper.TempoRewardWrapper:
        config: run4
  callback:
    - sb3_tempo.zoo.ZooTempoCallback:
        log_interval: 100

sb3_tempo/CMUHumanoid-Jog-v0: *tempo_run4
sb3_tempo/CMUHumanoid-Walk-v0: *tempo_run4
