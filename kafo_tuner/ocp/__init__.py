"""The crutch-orthosis optimal control problem and how it is solved: mesh, problem, reference cycle, settings, IPOPT."""
