site_name: formation_env
site_description: >-
  Leader-follower formation control of unicycle robots (Chen, Sun, Yang,
  IFAC 2008) as a PettingZoo environment and benchmark.
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  # System fonts: the site loads nothing from outside (it works offline and
  # tells no font service who reads it); scripts/docs_check.py checks this.
  font: false
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight

hooks:
  - scripts/docs_hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

exclude_docs: |
  /comparison/*.md
  /comparison-runs/*.md
  /optimum/*.md

nav:
  - Home: index.md
  - The environment: env.md
  - Scenarios: scenarios.md
  - Gallery: gallery.md
  - Policies: policies.md
  - Training: training.md
  - Batched simulation: batched.md
  - Realism: realism.md
  - "Gymnasium: Follower-v0": gymnasium.md
  - "Datasets: Minari": datasets.md
  - RL clients: rl_clients.md
  - Comparison: comparison.md
  - Benchmark: benchmark.md
  - Layout: layout.md
  - API reference:
      - formation_env: api/formation_env.md
      - formation_env.batch: api/batch.md
      - formation_env.follower: api/follower.md
      - formation_env.config: api/config.md
      - formation_env.actions: api/actions.md
      - formation_env.policy: api/policy.md
      - formation_env.baselines: api/baselines.md
      - formation_env.agents: api/agents.md
