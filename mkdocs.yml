site_name: cmg-gym
site_description: "Spacecraft attitude slews with a 4-CMG pyramid: a Gymnasium env, the Vadali-Krishnan (1995) steering controller, steering laws, task families and trained agents"
docs_dir: docs
# scripts/docs.sh builds with --strict: every warning (a broken link, an unresolved
# cross-reference, a missing snippet) fails the build.
strict: true
exclude_docs: |
  _ext/

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/_ext/hooks.py

plugins:
  - search
  - autorefs:
      # The env classes render twice, on their env page and in the API reference: a
      # reference goes to the nearer of the two.
      resolve_closest: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings are Markdown with no Google/NumPy sections: render them as written.
            docstring_style: null
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_if_no_docstring: true
            members_order: source
            heading_level: 1
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true

nav:
  - Home: index.md
  - Installation: installation.md
  - Quick start: quickstart.md
  - Environments:
      - CMGSlew-v0: envs/cmgslew-v0.md
      - CMGSlew-v1: envs/cmgslew-v1.md
      - CMGSteering-v0: envs/cmgsteering-v0.md
  - Task features and the benchmark:
      - Task features and families: tasks.md
      - Benchmark results: benchmark.md
  - The paper's controller: paper.md
  - The learned planner: learned_plan.md
  - Steering laws: steering.md
  - Agents: agents.md
  - Comparison report: report.md
  - Running on a cluster: cluster.md
  - Validation: validation.md
  - Performance: performance.md
  - Security: security.md
  - Conventions and public contracts: conventions.md
  - API reference:
      - api/index.md
      - cmg_gym:
          - api/cmg_gym.md
          - api/cmg_gym.bench.md
          - api/cmg_gym.cli.md
          - api/cmg_gym.config.md
          - api/cmg_gym.core.md
          - api/cmg_gym.env.md
          - api/cmg_gym.io.md
          - api/cmg_gym.kernel.md
          - api/cmg_gym.kernel_v1.md
          - api/cmg_gym.layout.md
          - api/cmg_gym.params.md
          - api/cmg_gym.physics.md
          - api/cmg_gym.rendering.md
          - api/cmg_gym.scenarios.md
          - api/cmg_gym.tasks.md
          - api/cmg_gym.transition.md
          - api/cmg_gym.vector_env.md
      - baselines:
          - api/baselines.md
          - api/baselines.benchmarks.md
          - api/baselines.campaign.md
          - api/baselines.cli_evaluate.md
          - api/baselines.cli_paper.md
          - api/baselines.cluster.md
          - api/baselines.demo.md
          - api/baselines.evaluation.md
          - api/baselines.families.md
          - api/baselines.feedback.md
          - api/baselines.learned_plan.md
          - api/baselines.min_time.md
          - api/baselines.min_time_policy.md
          - api/baselines.null_motion.md
          - api/baselines.open_loop.md
          - api/baselines.plan_dataset.md
          - api/baselines.policies.md
          - api/baselines.policy.md
          - api/baselines.reference.md
          - api/baselines.registry.md
          - api/baselines.reproduce.md
          - api/baselines.steering.md
          - api/baselines.steering_env.md
          - api/baselines.steering_kernel.md
      - training.agents:
          - api/training.agents.md
          - api/training.agents.action_map.md
          - api/training.agents.convert.md
          - api/training.agents.export.md
          - api/training.agents.format.md
          - api/training.agents.inference.md
          - api/training.agents.loading.md
          - api/training.agents.memory.md
          - api/training.agents.residual.md
          - api/training.agents.sb3_files.md
          - api/training.agents.sbx.md
          - api/training.agents.shipped.md
      - training.learning:
          - api/training.learning.md
          - api/training.learning.cluster.md
          - api/training.learning.demos.md
          - api/training.learning.imitation.md
          - api/training.learning.planner.md
          - api/training.learning.privileged.md
          - api/training.learning.residual.md
          - api/training.learning.rllib.md
          - api/training.learning.throughput.md
          - api/training.learning.train.md
          - api/training.learning.tune.md
          - api/training.learning.vec_env.md
      - training.evaluation:
          - api/training.evaluation.md
          - api/training.evaluation.benchmark.md
          - api/training.evaluation.compare.md
          - api/training.evaluation.plots.md
          - api/training.evaluation.report.md
          - api/training.evaluation.results.md
          - api/training.evaluation.stats.md
  - Contributing: contributing.md
  - Changelog: changelog.md
