# A few minutes on a laptop: Base and T on Lever, 2 seeds, 20 iterations of 16 envs, 10 episodes per split.
name: smoke
out: runs/bench/smoke
tasks: [lever]
methods: [base, t]
seeds: [0, 1]
train: {preset: quick, num_envs: 16, iterations: 20}
eval: {episodes: 10}
resources: {cpus: 1}
