# Table 7: VT-JointPretrain with one modality masked (zeroed) during RL: MaskT (vision only) and MaskV
# (touch only). V-Pretrain, T-Pretrain and unmasked VT-JointPretrain are Table 2's runs.
name: masking
table: table7
out: runs/bench/masking
tasks: [bottle_cap]
methods: [vt_joint_pretrain]
seeds: [0, 1, 2, 3]
train: {preset: paper, checkpoint_minutes: 10}
variants:
  - {name: maskT, train: {mask: tac}}
  - {name: maskV, train: {mask: vis}}
eval: {episodes: 100}
resources: {cpus: 8, gpus: 1}
estimate: {env_steps_per_s: 20000, startup_s: 60}
