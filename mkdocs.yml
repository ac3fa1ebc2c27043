site_name: depthswarm
site_description: Decentralized collision avoidance for robots from depth cameras, trained with distributed PPO.
docs_dir: docs
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Overview: index.md
  - Getting started: getting-started.md
  - The environment and scenes: environment.md
  - Training:
      - Training: training.md
      - Config reference: config-reference.md
  - Evaluation: evaluation.md
  - The shipped policy: policies.md
  - On a robot: robot.md
  - Clusters: clusters.md
  - Formats and contracts: contracts.md
  - Benchmarks: benchmarks.md
  - Results of the current release: results.md
  - Changelog: changelog.md
# The page generators and the data the results page is made from are not pages.
exclude_docs: |
  *.py
  eval/
  run_metrics/
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - pymdownx.superfences
validation:
  links:
    absolute_links: warn
    unrecognized_links: warn
    anchors: warn
