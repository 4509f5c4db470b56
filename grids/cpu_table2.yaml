# Table 2 at CPU scale: state (Base) and tactile (T) methods on BottleCap, Faucet and Lever, 3 seeds.
# The paper's T-Pretrain needs the t_mae weights (`vtdex methods`); T is the same tactile MLP from scratch.
# Budget per run: 800 PPO iterations x 128 envs x 32 steps = 3.28M env steps (the paper: ~16M on a GPU),
# then 100 deterministic episodes per split. On the 2-core development machine two runs go side by side
# (1 CPU each, about 1.5-2k env steps/s each): about 6 h for the 18 runs.
#   vtdex bench grids/cpu_table2.yaml --dry-run
#   vtdex bench grids/cpu_table2.yaml            # rerun at any time: finished runs are skipped, others resume
#   vtdex report runs/bench/cpu_table2 --out docs/results/cpu_table2
name: cpu_table2
table: table2
out: runs/bench/cpu_table2
tasks: [bottle_cap, faucet, lever]
methods: [base, t]
seeds: [0, 1, 2]
train: {preset: quick, num_envs: 128, iterations: 800, checkpoint_minutes: 2}
eval: {episodes: 100, splits: [seen, unseen], num_envs: 50}
resources: {cpus: 1}
max_retries: 3
estimate: {env_steps_per_s: 1500, eval_steps_per_s: 3000}
