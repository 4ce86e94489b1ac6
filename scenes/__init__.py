"""MuJoCo scenes built with MjSpec, one module per part: hands, objects and fixtures, worlds."""
