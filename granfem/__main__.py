"""``python -m granfem [SCENE.toml] [PETSc options]``: see granfem.cli."""

from granfem.cli import main

raise SystemExit(main())
