"""Viewers for MiniWave scenes: a meshcat 3D view (live in a notebook, or a self-contained HTML replay)."""
from pivot_r.viz.meshcat_viewer import MeshcatViewer, export_replay

__all__ = ["MeshcatViewer", "export_replay"]
