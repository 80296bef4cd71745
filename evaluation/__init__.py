"""Anthropose evaluation harness: synthetic trials rendered headless with Blender (the add-on's own rig code),
estimated with every method side by side, scored, and published as ``reports/<config>/``.

Run: ``python -m evaluation run render_configs/default.toml`` (see ``render_configs/README.md``).
"""
