"""The engines: the scalar interpreter (the definition) and the vectorized grid evaluator.

:mod:`~sortsketch.engine.interpreter` runs a program under one hole binding;
:mod:`~sortsketch.engine.vectorized` runs it over a whole hole grid and gives
exactly the interpreter's state traces.
"""
