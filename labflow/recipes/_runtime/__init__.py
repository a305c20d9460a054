"""What runs the recipes: the run context and its atomic commit (``runner``), parameter parsing and
checks (``params``), the registry of recipe names (``registry``), input resolution shared by recipes
(``inputs``), design checkpoints (``checkpoints``) and the cross-evaluation tables (``cross_tables``).

The recipe modules beside this package import from it; it imports no recipe.
"""
