# The SMAC-like battle (the default): the map and the scripted enemy are the top-level `map` and `enemy_ai`.
name: combat
tag: ${map}                 # names the output folder
num_envs: 32                # parallel battles collected at once
rollout_length: 40          # env steps per env per collector batch
max_steps: null             # the map's episode limit
kwargs: {}                  # more make_env arguments, e.g. {compile_battle: true} (the rules through torch.compile, bit for bit the same)
