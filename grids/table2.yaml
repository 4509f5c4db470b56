# Table 2 at the paper's scale: 4 methods x 6 tasks x 4 seeds, the original's PPO schedule per task
# (`--preset paper`: 200 envs, 2100-6000 iterations), 100 episodes per split. GPU machines: each run
# reserves one GPU (Ray sets CUDA_VISIBLE_DEVICES). The pretrained methods need their weight files
# (`vtdex methods`; put them under ~/.cache/vtdexmanip/weights/ on every node).
name: table2
table: table2
out: runs/bench/table2
tasks: [bottle_cap, faucet, lever, table_reorient, inhand_reorient, handover]
methods: [base, t_pretrain, v_pretrain, vt_joint_pretrain]
seeds: [0, 1, 2, 3]
train: {preset: paper, checkpoint_minutes: 10}
eval: {episodes: 100, splits: [seen, unseen]}
resources: {cpus: 8, gpus: 1}
max_retries: 3
estimate: {env_steps_per_s: 20000, eval_steps_per_s: 20000, startup_s: 60}
