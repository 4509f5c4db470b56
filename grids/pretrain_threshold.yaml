# Table 5: VT-JointPretrain pretrained on real tactile data binarized at 0.2 V (the released encoder),
# 0.55 V and 0.75 V, each trained with RL thresholds 0.01 / 0.5 / 1 N on BottleCap. The 0.55 V and 0.75 V
# encoders come from `vtdex data prepare --threshold-volts ...` + `vtdex pretrain --model vt`; put them at
# the paths below (relative to where vtdex bench runs) or edit them.
name: pretrain_threshold
table: table5
out: runs/bench/pretrain_threshold
tasks: [bottle_cap]
methods: [vt_joint_pretrain]
seeds: [0, 1, 2, 3]
train: {preset: paper, checkpoint_minutes: 10}
variants:
  - {name: pt0.2V-rl0.01, train: {tac_threshold: 0.01}}
  - {name: pt0.2V-rl0.5, train: {tac_threshold: 0.5}}
  - {name: pt0.2V-rl1.0, train: {tac_threshold: 1.0}}
  - {name: pt0.55V-rl0.01, train: {tac_threshold: 0.01, weights: {vt_mae: weights/vt_mae_0.55V/encoder.pt}}}
  - {name: pt0.55V-rl0.5, train: {tac_threshold: 0.5, weights: {vt_mae: weights/vt_mae_0.55V/encoder.pt}}}
  - {name: pt0.55V-rl1.0, train: {tac_threshold: 1.0, weights: {vt_mae: weights/vt_mae_0.55V/encoder.pt}}}
  - {name: pt0.75V-rl0.01, train: {tac_threshold: 0.01, weights: {vt_mae: weights/vt_mae_0.75V/encoder.pt}}}
  - {name: pt0.75V-rl0.5, train: {tac_threshold: 0.5, weights: {vt_mae: weights/vt_mae_0.75V/encoder.pt}}}
  - {name: pt0.75V-rl1.0, train: {tac_threshold: 1.0, weights: {vt_mae: weights/vt_mae_0.75V/encoder.pt}}}
eval: {episodes: 100}
resources: {cpus: 8, gpus: 1}
estimate: {env_steps_per_s: 20000, startup_s: 60}
