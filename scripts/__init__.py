"""The command-line tools (``python scripts/NAME.py``), installed as the package ``seagrasp_scripts`` so that
``[project.scripts]`` in pyproject.toml can put them on the PATH as ``seagrasp-NAME``."""
