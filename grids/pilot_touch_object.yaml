# The touch pilot's control: grids/pilot_touch.yaml with the hand's mount following each object (placement
# "object", the layout before protocol 2); everything else is protocol 2, so only the placement differs.
# Budget per run: 366 PPO iterations x 128 envs x 32 steps = 1.50M env steps; then 100 episodes per split,
# mean and sampled actions. Two runs side by side (one CPU each) on the 2-core development machine.
#   vtdex bench grids/pilot_touch_object.yaml --dry-run
#   vtdex bench grids/pilot_touch_object.yaml            # rerun at any time: finished runs are skipped, others resume
#   vtdex report runs/bench/pilot_touch runs/bench/pilot_touch_object --out docs/results/pilot_touch
name: pilot_touch_object
table: table2
out: runs/bench/pilot_touch_object
tasks: [bottle_cap, lever]
methods: [base, t]
seeds: [0, 1, 2, 3, 4]
train: {preset: quick, num_envs: 128, iterations: 366, checkpoint_minutes: 5}
variants:
  - {name: object_mount, train: {task_set: {placement: object}}}
eval: {episodes: 100, splits: [seen, unseen], num_envs: 50}
resources: {cpus: 1}
max_retries: 3
estimate: {env_steps_per_s: 1800, eval_steps_per_s: 3000}
