"""The second robot: PyBullet's Unitree A1 (12 joints), its gaits, motor model, faults and datasets.

PyBullet is imported only when a trial runs.
"""
