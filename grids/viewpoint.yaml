# Table 4, viewpoints: V-Pretrain and VT-JointPretrain on BottleCap seen from the arm and a third-person
# camera (the ego-centric runs are Table 2's; report both folders together).
name: viewpoint
table: table4
out: runs/bench/viewpoint
tasks: [bottle_cap]
methods: [v_pretrain, vt_joint_pretrain]
seeds: [0, 1, 2, 3]
train: {preset: paper, checkpoint_minutes: 10}
variants:
  - {name: arm, train: {camera: arm}}
  - {name: third, train: {camera: third}}
eval: {episodes: 100}
resources: {cpus: 8, gpus: 1}
estimate: {env_steps_per_s: 20000, startup_s: 60}
