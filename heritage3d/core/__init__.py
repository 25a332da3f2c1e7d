"""The core every stage builds on: typed configs, the workspace's paths, reruns, errors,
the label schema, atomic I/O, camera geometry, COLMAP models, point clouds and meshes.

Nothing here imports a stage; stages import from here (cli -> pipeline -> stages -> core).
"""
