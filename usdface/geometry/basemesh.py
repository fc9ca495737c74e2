"""The generic base face mesh's conventions: the landmark names every fitted face shares.

The mesh itself is derived from the CC0 MakeHuman head by ``scripts/derive/make_basemesh.py``
and shipped as ``usdface/resources/base.usda``; :mod:`usdface.usd.basemesh` reads and
writes it.
"""

from __future__ import annotations

#: The landmark names every usdface input uses (anthropometric; ``_r`` is the subject's right).
FEATURE_NAMES = (
    "glabella", "nasion", "pronasale", "subnasale", "alare_r", "alare_l",
    "endocanthion_r", "endocanthion_l", "exocanthion_r", "exocanthion_l",
    "palpebrale_superius_r", "palpebrale_superius_l", "palpebrale_inferius_r", "palpebrale_inferius_l",
    "brow_inner_r", "brow_inner_l", "brow_outer_r", "brow_outer_l",
    "cheilion_r", "cheilion_l", "labiale_superius", "labiale_inferius", "stomion",
    "pogonion", "menton", "zygion_r", "zygion_l", "gonion_r", "gonion_l",
)
