site_name: airl_torchrl
site_description: Off-policy AIRL, DAC, doubly-robust critics and reward transfer as composable TorchRL components
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  lab/
  img/*.md
  curves/
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The main job (quickstart): quickstart.md
  - Concepts:
      - Environments: concepts/environments.md
      - Demonstrations and files: concepts/data.md
      - "Imitation: DAC and off-policy AIRL": concepts/imitation.md
      - Doubly-robust critic: concepts/doubly-robust.md
      - Transfer, MCP, random starts: concepts/transfer.md
      - Composing your own loop: concepts/composition.md
      - Sweeps: concepts/sweeps.md
      - Reliability: concepts/reliability.md
      - Performance: concepts/performance.md
  - Results:
      - "Chapter 3: experts and imitation": results/chapter3.md
      - "Chapter 4: doubly-robust critic": results/chapter4.md
      - "Chapter 5: transfer": results/chapter5.md
  - API:
      - Guide: api.md
      - Losses: reference/objectives.md
      - Transforms: reference/transforms.md
      - Networks: reference/modules.md
      - Agents: reference/agents.md
      - Training: reference/training.md
      - Data, envs, files: reference/data.md
      - Configs and CLI: reference/configs.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
