# Table 3 at the paper's scale: the 14 benchmarked methods on the 6 tasks, 4 seeds (the report gives the
# six-task mean per method, and every task in Table 2's layout).
name: table3
table: table3
out: runs/bench/table3
tasks: [bottle_cap, faucet, lever, table_reorient, inhand_reorient, handover]
methods: [t, v, v_t, v_mvp, v_voltron, v_r3m, v_clip, v_resnet18, vt_mvp, vt_voltron, vt_r3m, vt_clip,
          vt_resnet18, vt_joint_pretrain]
seeds: [0, 1, 2, 3]
train: {preset: paper, checkpoint_minutes: 10}
eval: {episodes: 100, splits: [seen, unseen]}
resources: {cpus: 8, gpus: 1}
max_retries: 3
estimate: {env_steps_per_s: 20000, eval_steps_per_s: 20000, startup_s: 60}
