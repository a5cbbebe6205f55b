# The documentation site: `python docs/build.py` (strict: a warning fails the build).
site_name: vgjax
site_description: Videogrammetric modal identification in JAX
docs_dir: docs
site_dir: build/site
strict: true
exclude_docs: |
  build.py
  hooks.py
theme:
  name: material
  features: [navigation.sections, content.code.copy]
hooks:
  - docs/hooks.py
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false
      include_source: true
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false  # shapes and units are in the text, not in annotations
            show_source: false
            show_root_heading: true
            show_signature_annotations: false
            separate_signature: false
            merge_init_into_class: true
            members_order: source
            filters: public
nav:
  - Home: index.md
  - Architecture: architecture.md
  - Notebooks:
      - The seed paper's antenna test: notebooks/01_seed_paper_antenna.ipynb
      - Joint fit against the Cramér–Rao bound: notebooks/02_joint_refinement.ipynb
      - Calibration from OpenCV's stereo images: notebooks/03_calibration_opencv_stereo.ipynb
      - NExT + ERA on ambient data: notebooks/04_ambient_next_era.ipynb
      - Rendered video to modes: notebooks/05_rendered_video_to_modes.ipynb
      - Target-less tracking of a striped beam: notebooks/06_targetless_striped_beam.ipynb
      - Planning a test: notebooks/07_planning_a_test.ipynb
      - Full-field modes and a magnified video: notebooks/08_fullfield_modes.ipynb
  - API reference:
      - Cameras and calibration: api/camera.md
      - Video, detection, tracking (targets and subsets): api/tracking.md
      - Triangulation: api/triangulation.md
      - ERA and mode selection: api/era.md
      - Two-stage pipeline: api/pipeline.md
      - Joint fit: api/joint.md
      - Full-field modes and magnified videos: api/fullfield.md
      - Results and files: api/results.md
      - Simulation: api/simulate.md
      - Plots: api/plot.md
      - Projects and CLI: api/project.md
      - Campaigns on Dask: api/batch.md
      - "Numerics on the CPU: linear algebra, BLAS threads, order statistics, host arrays": api/linalg.md
      - Errors and warnings: api/errors.md
