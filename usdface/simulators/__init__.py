"""The capture simulator: synthetic subjects with ground truth.

* :mod:`usdface.simulators.makehuman`: the shipped CC0 MakeHuman head and its shape targets;
* :mod:`usdface.simulators.subject`: a seeded identity, its exact surface (``truth.usda``),
  landmarks with clicking error, and :func:`~usdface.simulators.subject.make_subject`;
* :mod:`usdface.simulators.scanner`: a simulated cylindrical range scanner (``scan.ply``).
"""
