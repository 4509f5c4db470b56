# Table 4, RL tactile thresholds: T-Pretrain and VT-JointPretrain on BottleCap with the pads'
# binarization threshold at 0.01 N (the default), 0.5 N and 1 N.
name: rl_threshold
table: table4
out: runs/bench/rl_threshold
tasks: [bottle_cap]
methods: [t_pretrain, vt_joint_pretrain]
seeds: [0, 1, 2, 3]
train: {preset: paper, checkpoint_minutes: 10}
variants:
  - {name: default}
  - {name: thr0.5, train: {tac_threshold: 0.5}}
  - {name: thr1.0, train: {tac_threshold: 1.0}}
eval: {episodes: 100}
resources: {cpus: 8, gpus: 1}
estimate: {env_steps_per_s: 20000, startup_s: 60}
