"""Meta-World language suite (the RoboCasa stand-in): Meta-World v3 tasks with instructions and objects."""
