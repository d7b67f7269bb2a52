"""Everything that is packaged inside an FMU.

``fmus.model`` holds the pure plant, reference and controller math (stdlib and
numpy only, no FMI import).  It uses only relative imports so that the FMU
build can bundle it under a name unique to each FMU.
"""
