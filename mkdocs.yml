# The docs site: `mkdocs build --strict` (in .ci/run; a broken link, a page missing from the nav or a docstring
# that does not render is an error), `mkdocs serve` to read it while editing. Sources under docs/, the API pages
# from the docstrings (mkdocstrings, static analysis: nothing is imported, so torch, rclpy and pyrealsense2 are
# not needed to build). The built site works offline: no web fonts, no CDN (tests/test_docs.py checks).
site_name: jaxgrasp
site_description: Planar robotic grasp detection in JAX/Flax, with real documentation
docs_dir: docs
site_dir: site
# Pages link to each other by relative .md paths, so the same files read on GitHub. Without a site_url the
# built pages use relative links too and open from file://, except search: Material runs it in a web worker,
# which Chromium does not start from file:// (it would fetch a shim from unpkg), so serve the folder for search:
# `python -m http.server -d site` (tests/test_docs.py does, and checks it answers with the network cut off).
use_directory_urls: false
strict: true
# Generated run records under docs/results/ are data the pages link to, not pages.
exclude_docs: |
  results/**/*.md
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  font: false            # no Google Fonts: the system's fonts, so nothing is fetched at view time
  features:
    - navigation.sections
    - navigation.footer
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: teal

plugins:
  - search
  - autorefs
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings say why in prose with ``code`` and indented examples; no Args:/Returns: sections.
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            members_order: source
            filters: ["!^_"]
            show_submodules: false
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.inlinehilite
  # benchmarks.md includes benchmarks/README.md (one copy of the figures); a missing file is an error.
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true

nav:
  - Home: index.md
  - Install: install.md
  - Quickstart: quickstart.md
  - Training on Cornell, Jacquard and the crops: training.md
  - Transfer learning: transfer.md
  - Your own objects: own-objects.md
  - The robot side: robot.md
  - Runtimes, the wheel, a node that keeps up: runtimes.md
  - ROS 2 and RealSense: ros-realsense.md
  - Coming from GG-CNN or GR-ConvNet: from-ggcnn.md
  - Reliability: reliability.md
  - Reproducing the paper:
      - Overview: paper.md
      - Synthetic tables: results.md
      - Real Cornell crops: real-crops.md
  - Benchmarks: benchmarks.md
  - Design notes:
      - Layout, where to change what: layout.md
      - Measurements behind choices: design-notes.md
  - API reference:
      - Overview: api/index.md
      - jaxgrasp.detect: api/detect.md
      - jaxgrasp.frames: api/frames.md
      - jaxgrasp.decode: api/decode.md
      - jaxgrasp.grasp: api/grasp.md
      - jaxgrasp.camera_grasps: api/camera_grasps.md
      - jaxgrasp.checkpoint: api/checkpoint.md
      - jaxgrasp.pretrained: api/pretrained.md
      - jaxgrasp.transfer: api/transfer.md
      - jaxgrasp.paths: api/paths.md
      - jaxgrasp.models: api/models.md
      - jaxgrasp.data: api/data.md
      - jaxgrasp.training: api/training.md
      - jaxgrasp.export: api/export.md
      - jaxgrasp.export_runtime: api/export_runtime.md
      - jaxgrasp.robot: api/robot.md
      - jaxgrasp.ros: api/ros.md
      - jaxgrasp.realsense: api/realsense.md
      - jaxgrasp.capture, jaxgrasp.label: api/label.md
      - jaxgrasp.sim: api/sim.md
      - jaxgrasp.torch: api/torch.md
      - jaxgrasp.commands: api/commands.md
      - jaxgrasp.errors, runtime, figures: api/errors-runtime.md
