"""Test session set-up: headless GL backend before anything imports mujoco."""

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")
