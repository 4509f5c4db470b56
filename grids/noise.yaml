# Table 6: tactile noise. v1: trained without noise, deployed with Gaussian force noise sigma; v2: the same
# policies deployed with noise and hysteresis binarization (a bit turns on above 0.5 N, off below 0.01 N);
# v3: trained with noise 0.1 N, deployed with noise sigma. Every run is evaluated under all conditions.
name: noise
table: table6
out: runs/bench/noise
tasks: [bottle_cap]
methods: [vt_joint_pretrain]
seeds: [0, 1, 2, 3]
train: {preset: paper, checkpoint_minutes: 10}
variants:
  - {name: default}
  - {name: noise0.1, train: {tac_noise: 0.1}}
evals:
  - {name: default}
  - {name: noise0.01, tac_noise: 0.01}
  - {name: noise0.1, tac_noise: 0.1}
  - {name: noise1.0, tac_noise: 1.0}
  - {name: hyst-noise0.01, tac_noise: 0.01, tac_hysteresis: [0.01, 0.5]}
  - {name: hyst-noise0.1, tac_noise: 0.1, tac_hysteresis: [0.01, 0.5]}
  - {name: hyst-noise1.0, tac_noise: 1.0, tac_hysteresis: [0.01, 0.5]}
eval: {episodes: 100}
resources: {cpus: 8, gpus: 1}
estimate: {env_steps_per_s: 20000, startup_s: 60}
