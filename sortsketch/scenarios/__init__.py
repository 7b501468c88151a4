"""The bundled scenarios (``NAME.toml`` package data): the simulated people of the
paper's three tasks, one file per bundled sketch (format: ``docs/scenarios.md``)."""
