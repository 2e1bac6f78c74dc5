site_name: torchrl-marl-attack
site_description: How robust is a cooperative multi-agent RL team when one of its agents is compromised?
repo_url: https://github.com/torchrl-marl-attack/torchrl-marl-attack
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            # the docstrings name several parameters on one line ("seed, stream: ...") and annotate in the
            # signature, not in the docstring: griffe's checks for either are off
            docstring_options: {warn_unknown_params: false, warn_missing_types: false}
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
markdown_extensions:
  - tables
  - admonition
  - toc: {permalink: true}
  - pymdownx.superfences
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - Attack your TorchRL team: tutorials/attack-your-torchrl-team.md
      - Add a crafter: tutorials/add-a-crafter.md
      - Add a loss: tutorials/add-a-loss.md
      - Add a task: tutorials/add-a-task.md
  - Guide:
      - Reproducing the paper: guide/paper.md
      - Teams (bring your own, any env): guide/teams.md
      - Attacks (targets and crafters): guide/attacks.md
      - Threat models: guide/threat-models.md
      - Defences: guide/defences.md
      - The grid and its report: guide/grid.md
      - Across teams: guide/across-teams.md
      - Extending (registries): guide/extending.md
      - Honest protocol (seed streams, selection): guide/protocol.md
      - The combat scenario and the team: guide/battle.md
  - Results:
      - Leaderboard: results/leaderboard.md
      - The paper's tables: results/paper.md
      - Threat models: results/threat-models.md
      - Defences: results/defences.md
      - Defences on 1000 battles: results/defences-1000.md
      - Across teams: results/across-teams.md
      - Teams trained by TorchRL: results/torchrl-teams.md
      - A continuous-action team: results/continuous-team.md
      - Speed: results/speed.md
  - Architecture: architecture.md
  - API reference: reference/api.md
  - Shipped checkpoints: reference/checkpoints.md
  - Registries: reference/registries.md
  - Known gaps: known-gaps.md
