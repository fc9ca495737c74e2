"""The eyelids' margin angles: their rest positions, gains with the gaze and physical ranges (the gaze stage
generates lid angles from them; the motion stage bounds what a lid can do by their ranges)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LidParams:
    """Lid margin angles: rotations about the eye's horizontal axis through the globe's centre.

    Angles are degrees of elevation above the eye's optical axis at rest (positive up), measured
    in the eye's vertical plane: the upper margin at upper_open_deg, the lower at lower_open_deg.

    Attributes
    ----------
    upper_open_deg, lower_open_deg : float
        Rest margins: the upper lid about 1.5 mm below the upper limbus and the lower lid at the
        lower limbus (clinical norms: margin-reflex distances MRD1 about 4-4.5 mm, MRD2 about
        5 mm); on a 12 mm globe with the limbus (radius 5.85 mm) 10.5 mm in front of the centre
        that is atan(4.35 / 10.5) = 22.5 deg and -atan(5.85 / 10.5) = -29 deg. The stage should
        pass the fitted face's own margin angles.
    upper_gain, lower_gain : float
        Lid elevation per degree of gaze elevation. The upper lid follows vertical gaze about
        1:1, in saccades as in slow movements (Becker & Fuchs 1988, J Neurophysiol 60:1227):
        1.0. The lower lid moves less: 0.7, our reading of Read, Collins, Carney & Iskander 2006
        (the palpebral aperture narrows from 9.7 to 6.4 mm at 40 deg downgaze, which on a 12 mm
        globe with an upper gain of 1 needs a lower gain of about 0.7).
    upper_share : float
        Share of the open gap the upper lid closes in a blink; the margins meet at
        lower + (1 - upper_share) * (upper - lower). 0.85: the lower lid moves little in a blink
        (Doane 1980, Am J Ophthalmol 89:507, mostly horizontally).
    upper_range_deg, lower_range_deg : (float, float)
        Physical range of each margin (eye-local elevation, degrees). Defaults: upper from -45 to
        +40, lower from -55 to +10 (choices covering the gaze range times the gains).
    """

    upper_open_deg: float = 22.5
    lower_open_deg: float = -29.0
    upper_gain: float = 1.0
    lower_gain: float = 0.7
    upper_share: float = 0.85
    upper_range_deg: tuple = (-45.0, 40.0)
    lower_range_deg: tuple = (-55.0, 10.0)
