"""The capture simulator: synthetic subjects with ground truth.

* :mod:`usdface.samples.makehuman`: the shipped CC0 MakeHuman head and its shape targets;
* :mod:`usdface.samples.subject`: a seeded identity, its exact surface (``truth.usda``),
  landmarks with clicking error, and :func:`~usdface.samples.subject.make_subject`;
* :mod:`usdface.samples.scanner`: a simulated cylindrical range scanner (``scan.ply``).
"""
