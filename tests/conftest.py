import os

# Headless rendering for the render tests (Mesa llvmpipe through EGL works without a display).
os.environ.setdefault("MUJOCO_GL", "egl")
