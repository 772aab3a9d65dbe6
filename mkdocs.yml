# The docs site: `make docs` runs `mkdocs build --strict` (warnings and broken links fail).
# docs/gen_reference.py is a hook: it writes the reference pages from the code and fails the
# build when a page names a command, flag or config key that does not exist.
site_name: microrig
site_description: Control daemon of a two-microscope micro-assembly rig
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/gen_reference.py
exclude_docs: |
  *.py
  __pycache__/
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
nav:
  - Home: index.md
  - Tutorials:
      - The simulated rig in 10 minutes: tutorials/simulated-rig.md
      - Bring-up of a real rig: tutorials/real-rig-bring-up.md
  - How-to guides:
      - Calibrate and check drift: how-to/calibrate.md
      - Add a stage controller driver: how-to/add-stage-driver.md
      - Add a camera: how-to/add-camera.md
      - Tune the gains: how-to/tune-gains.md
      - Run as a service: how-to/service.md
      - Secure the network: how-to/secure-network.md
      - Replay and compare a recording: how-to/replay.md
      - Recover from holds and faults: how-to/recover.md
  - Reference:
      - Command line: reference/cli.md
      - Configuration keys: reference/config.md
      - Telemetry and commands: reference/telemetry.md
      - Recording channels: reference/recording.md
      - Messages (troubleshooting): reference/messages.md
      - Modules: reference/modules.md
  - Explanation:
      - Geometry: explanation/geometry.md
      - Geometry findings: explanation/geometry-findings.md
      - Control law: explanation/control.md
      - Vision and calibration: explanation/vision.md
      - Modes and holds: explanation/modes.md
      - Drivers and the wire: explanation/drivers.md
      - Why MkDocs: explanation/why-mkdocs.md
      - Decisions:
          - decisions/index.md
          - 0001 Increments, not jog: decisions/0001-increments-vs-jog.md
          - 0002 Pinning malloc's thresholds: decisions/0002-malloc-pinning.md
          - 0003 Carrying a hidden part: decisions/0003-carrying-a-hidden-part.md
          - 0004 Refusing out-of-view goals: decisions/0004-refusing-out-of-view-goals.md
          - 0005 Resume is confirmed: decisions/0005-resume-confirmation.md
          - 0006 Config schema by hand + pint: decisions/0006-config-schema-by-hand.md
          - 0007 JPEG recordings: decisions/0007-jpeg-recordings.md
          - 0008 Local e-stop datagram socket: decisions/0008-local-estop-socket.md
          - 0009 Queries between cycles: decisions/0009-queries-between-cycles.md
  - Performance: performance.md
