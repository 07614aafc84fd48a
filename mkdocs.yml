# The documentation site: `pip install -e ".[docs]" && mkdocs build --strict` (offline; .ci/run
# builds it into a temporary folder). The user guide is docs/; the study pages stay beside their
# runs (results/<study>/README.md, benchmarks/README.md) and README.md is the home page: the hook
# docs/_hooks/repo_pages.py builds them in at their repository paths and checks their links.
site_name: fdio_jax
site_description: FDIO (Frequency Decomposed Inertial Odometry) in JAX/Flax, with its baselines, data readers, training and evaluation
docs_dir: docs
exclude_docs: |
  _hooks/
hooks:
  - docs/_hooks/repo_pages.py
  # the docstring examples of the public API run during the build
  - docs/_hooks/doctests.py
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.suggest

markdown_extensions:
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.details

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: google
            # The docstrings are Google style at 2-space indentation, several parameters often
            # described together ("window, stride: ..."), a Returns section as one description.
            docstring_options:
              returns_multiple_items: false
              returns_named_value: false
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            heading_level: 2
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            show_if_no_docstring: true

nav:
  - Home: README.md
  - User guide:
      - Install and quick start: quickstart.md
      - Models: models.md
      - Data formats:
          - data.md
          - Your own recordings (CSV): recording_format.md
          - ADVIO: advio.md
          - Data limits: data_limits.md
      - Training: training.md
      - Multi-host training: multihost.md
      - Evaluation and metrics: evaluation.md
      - Predict, stream, export: inference.md
      - FDIO's choices: fdio.md
      - The canonical frame: canonical_frame.md
      - The filter (TLIO-style EKF): filter.md
  - Studies:
      - results/README.md
      - Reproduction on OxIOD: results/oxiod/README.md
      - Reproduction on simulated data: results/synthetic/README.md
      - Trajectory losses: results/trajloss/README.md
      - Across datasets: results/cross_dataset/README.md
      - Benchmarks: benchmarks/README.md
  - API reference:
      - fdio_jax.ops: api/ops.md
      - fdio_jax.models: api/models.md
      - fdio_jax.config: api/config.md
      - fdio_jax.data: api/data.md
      - fdio_jax.eval: api/eval.md
      - fdio_jax.train: api/train.md
      - fdio_jax.inference: api/inference.md
      - fdio_jax.filter: api/filter.md
      - fdio_jax.array_types: api/array_types.md
      - fdio_jax.errors, choices: api/errors.md
