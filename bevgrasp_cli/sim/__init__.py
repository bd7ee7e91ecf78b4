"""The pybullet world: a table with boxes, bottles and blocks, rendered to capture folders.

:mod:`bevgrasp_cli.sim.world` builds and renders seeded scenes (:class:`~.world.World`);
:mod:`bevgrasp_cli.sim.simulate` writes them as capture folders with ground truth
(``bevgrasp simulate``). pybullet is imported lazily, inside the functions that need it, so the
pipeline and ``bevgrasp --help`` never load it. Frames and units follow ``docs/conventions.md``.
"""
