# The documentation site: `mkdocs build --strict` (tests/test_docs_site.py runs it; any
# warning fails). Pages are docs/*.md; the env pages' tables are generated from the code
# by docs/hooks/sync_env_docs.py, the API reference from the docstrings by mkdocstrings.
site_name: sync-env
site_description: Networked robot manipulators synchronising with a leader, as a PettingZoo parallel environment.
repo_url: https://github.com/sync-env/sync-env
repo_name: sync-env/sync-env
edit_uri: blob/main/docs/
docs_dir: docs
copyright: Copyright &copy; the sync-env developers (MIT licence)

exclude_docs: |
  hooks/
  models/
  benchmark-robots/runs/
  benchmark-digraphs/runs/
  benchmark-digraphs-rl/runs/

hooks:
  - docs/hooks/sync_env_docs.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  # the tutorial notebook as a page; its outputs are not committed, and the tests run
  # it (tests/test_tutorial.py), so the build shows its code unless a publishing
  # build sets SYNC_ENV_DOCS_EXECUTE=true to run it and show its outputs
  - mkdocs-jupyter:
      include: ["tutorial.ipynb"]
      execute: !ENV [SYNC_ENV_DOCS_EXECUTE, false]
      allow_errors: false
      include_source: true
      cache: false  # its cache would be written into the working directory
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            separate_signature: true
            show_signature_annotations: true
            extensions:
              - docs/hooks/griffe_sync_env.py:SyncEnvLayout

validation:
  nav:
    omitted_files: info
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Environments:
      - envs/index.md
      - Paper-v1: envs/paper.md
      - RL-v1: envs/rl.md
      - RL benchmark tasks: envs/rl-tasks.md
      - SingleAgent-v1: envs/single-agent.md
  - Theory:
      - theory/index.md
      - Directed graphs: theory/directed-graphs.md
  - Errata: errata.md
  - Usage: usage.md
  - Your own task: tasks.md
  - Clients: clients.md
  - Tutorial: tutorial.ipynb
  - RL: RL.md
  - RL benchmark: RL-benchmark.md
  - Results:
      - Paper reproduction: reproduce/table.md
      - UR5 reproduction: reproduce-ur5/table.md
      - Ten-link arm reproduction: reproduce-planar10/table.md
      - Controller benchmark: benchmark/summary.md
      - Robots benchmark: benchmark-robots/summary.md
      - Digraph benchmark: benchmark-digraphs/summary.md
      - Digraph benchmark (rl): benchmark-digraphs-rl/summary.md
      - Simulator speed: bench.md
  - API reference:
      - sync_env: api/sync_env.md
      - sync_env.agents: api/agents.md
      - sync_env.baselines: api/baselines.md
  - Changelog: changelog.md
