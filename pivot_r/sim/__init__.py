"""MiniWave, the MuJoCo task suite: scene, objects, skills, tasks, instructions, IK, progress, the env.

Nothing is imported here on purpose: `pivot_r.sim.skills` and `pivot_r.sim.instructions` are pure Python and
must stay importable without loading MuJoCo (data loaders and parsers use them); `pivot_r.sim.env` loads it.
"""
