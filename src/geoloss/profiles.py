"""The profiles: how much every chapter computes, in one registry.

=========  ===============================================  ==================================
profile    for                                              rendering of the synthetic suite
=========  ===============================================  ==================================
``smoke``  CI: seconds to a couple of minutes per chapter   1/200 of the thesis' image counts
``book``   a 2-core CPU machine (what ``make book`` runs)   1/20
``paper``  a GPU and the real datasets: the thesis'         the thesis' counts, full resolution
=========  ===============================================  ==================================

Each chapter's papermill parameters at a profile live in ``book/params/<profile>.yaml``
(:mod:`geoloss.book`); what the suite renders at a profile is the :class:`Profile` here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from geoloss.errors import GeolossError

__all__ = ["PROFILES", "Profile", "get_profile"]


@dataclass(frozen=True)
class Profile:
    """A profile and how much the suite renders at it: frames = thesis count × ``frame_scale``
    (at least the minimums), images at ``image_scale[camera]`` times the camera's resolution;
    ``shadows``: whether frames cast shadow rays by default."""

    name: str
    purpose: str
    frame_scale: float
    min_train: int
    min_test: int
    min_sequence: int
    image_scale: dict[str, float] = field(default_factory=dict)
    shadows: bool = False


PROFILES: dict[str, Profile] = {
    "smoke": Profile("smoke", "CI: tiny data, seconds to minutes per chapter", 1 / 200, 12, 6, 6,
                     {"dslr": 1 / 6, "kinect7scenes": 0.5, "kinect_turtlebot": 0.5}),
    "book": Profile("book", "a 2-core CPU machine: scaled-down data, heads on frozen features",
                    1 / 20, 40, 20, 10, {"dslr": 0.25, "kinect7scenes": 1.0, "kinect_turtlebot": 1.0}),
    "paper": Profile("paper", "a GPU and the real datasets: the thesis' settings", 1.0, 1, 1, 1,
                     {"dslr": 1.0, "kinect7scenes": 1.0, "kinect_turtlebot": 1.0}, shadows=True),
}


def get_profile(profile: str | Profile) -> Profile:
    """The :class:`Profile` named ``profile`` (a :class:`Profile` is returned as it is)."""
    if isinstance(profile, Profile):
        return profile
    if profile not in PROFILES:
        raise GeolossError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
    return PROFILES[profile]
