# The touch pilot: does touch help once the hand must find the object? Base and T on BottleCap and Lever,
# 5 seeds, under the task's mount (protocol 2, the default). grids/pilot_touch_object.yaml is the same grid
# under the mount that follows the object (placement "object", the layout before protocol 2).
# Budget per run: 366 PPO iterations x 128 envs x 32 steps = 1.50M env steps; then 100 episodes per split,
# mean and sampled actions. Two runs side by side (one CPU each) on the 2-core development machine.
#   vtdex bench grids/pilot_touch.yaml --dry-run
#   vtdex bench grids/pilot_touch.yaml            # rerun at any time: finished runs are skipped, others resume
#   vtdex report runs/bench/pilot_touch --out docs/results/pilot_touch
name: pilot_touch
table: table2
out: runs/bench/pilot_touch
tasks: [bottle_cap, lever]
methods: [base, t]
seeds: [0, 1, 2, 3, 4]
train: {preset: quick, num_envs: 128, iterations: 366, checkpoint_minutes: 5}
variants:
  - {name: task_mount}
eval: {episodes: 100, splits: [seen, unseen], num_envs: 50}
resources: {cpus: 1}
max_retries: 3
estimate: {env_steps_per_s: 1800, eval_steps_per_s: 3000}
