"""Verdicts as records: what a chapter concluded about one of the thesis' claims.

A chapter's verdict functions (:mod:`geoloss.experiments`) return :class:`Verdict` records; a
notebook displays them (:func:`show`), and each displayed record carries, beside its Markdown
(what the book renders), the record itself as JSON under the mimetype :data:`MIME`. The results
chapter reads those records back from the executed chapters (:func:`read_chapters`) instead of
reading the rendered prose, and lists every claim of :data:`CLAIMS` with its status
(:func:`claims_table`): a claim no executed chapter judged is *not tested here*, with why.

The claims are stated in our own words, each with the thesis' section label and the table,
figure or equation label that holds its numbers (the thesis' LaTeX labels, which a reader can
search for in the thesis).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from geoloss.errors import DataError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["CLAIMS", "MIME", "STATUSES", "Claim", "Verdict", "claim", "claims_markdown", "claims_table",
           "combine", "read_chapter", "read_chapters", "show"]

#: the mimetype under which a displayed verdict carries its record (JSON) beside its Markdown
MIME = "application/vnd.geoloss.verdict+json"

#: the words a verdict may say: the run bears the claim out, contradicts it, cannot tell, or
#: does not test it (a :attr:`Verdict.why` then says why)
STATUSES = ("confirmed", "refuted", "inconclusive", "not tested here")


@dataclass(frozen=True)
class Claim:
    """One claim of the thesis, in our words: ``id`` (stable key), ``claim``, the thesis'
    ``section`` label, the ``label`` of its table / figure / equation, the ``chapter`` that tests
    it, and ``untested`` (why, where the book does not test it at all)."""

    id: str
    claim: str
    section: str
    label: str
    chapter: str
    untested: str = ""


_C = Claim
#: every claim of the thesis the book lists (abstract, results, conclusions), in book order
CLAIMS: tuple[Claim, ...] = (
    _C("lidar-renders", "a localiser trained on images rendered from a Poisson mesh of a laser scan localises "
       "real images far worse than one trained on real images (Experiment 0.1: about a metre and twenty degrees)",
       "ch:methods:s:exp:ss:init", "fig:pointcloudmesh", "0.1-lidar-renders"),
    _C("lidar-causes", "the mesh's artefacts and the scan's sparsity are what costs that accuracy",
       "ch:methods:s:exp:ss:init", "fig:pointcloudmesh", "0.1-lidar-renders"),
    _C("westwing-symmetry", "surveying the whole West Wing does not give a usable reconstruction, and the visually "
       "symmetric, texture-poor hallway is what breaks it (region by region the hallway still fails)",
       "ch:methods:s:exp:ss:init", "tab:failedwestwing", "0.2-building-photogrammetry"),
    _C("plain-photos-fail", "photographing the plain lab photo by photo does not give a usable reconstruction, "
       "although the room is small", "ch:methods:s:exp:init:roomscale", "tab:sfmresults", "0.3-room-photogrammetry-plain"),
    _C("amcl-hallway", "AMCL on depth scans loses the robot for good in the symmetric hallways",
       "ch:methods:s:exp:ss:init", "fig:floormap", "0.4-amcl-baseline"),
    _C("depth-odometry-insufficient", "depth and odometry alone cannot localise in such a hallway; images (a network) can",
       "ch:methods:s:exp:ss:init", "fig:floormap", "0.4-amcl-baseline"),
    _C("rich-sfm", "with texture added and filmed as video, the lab reconstructs: nearly every frame registers, "
       "which the plain lab did not", "ch:resdis:s:photo", "tab:sfmresults", "1.1-room-photogrammetry-rich"),
    _C("rich-network", "networks trained on the rich lab's labels localise far better, in position and rotation, "
       "than networks trained on the plain lab's", "ch:resdis:s:photo", "tab:featurerichcomp",
       "1.1-room-photogrammetry-rich"),
    _C("lab-accuracy", "the proposed network trained on the lab's photogrammetry labels localises to about a "
       "tenth of a metre and under a degree (the abstract's figure)", "ch:resdis:s:photo", "tab:featurerichcomp",
       "1.1-room-photogrammetry-rich"),
    _C("video-pipeline", "a few minutes of video of a room (about 330 s) are all the pipeline needs to make a "
       "localiser for it", "ch:methods:s:exp:ss:photo:sss:roomscalehighfeat", "tab:sfmresults",
       "1.1-room-photogrammetry-rich"),
    _C("lossforms-id6", "on 7Scenes Chess the proposed loss (ID 6) gives lower median errors than PoseNet's "
       "default loss (ID 0) in position and rotation", "ch:resdis:s:lossfunctionform", "tab:lossforms",
       "2.1-loss-formulations"),
    _C("theta-reading", "θ, the angle in the geometric term, is measured against the camera's viewing direction "
       "(the figure's reading, not the symbol list's position vector), and that reading trains the better network",
       "ch:resdis:s:lossfunctionform", "fig:geolossdiag", "2.1-loss-formulations"),
    _C("factor-rotation", "the rotation factor 1.5 gives a lower median rotation error than 1.2 or 1.8",
       "ch:resdis:s:hyperparamtune", "eq:lossterm", "2.2-hyperparameters"),
    _C("factor-position", "moving the rotation factor from 1.5 to 1.2 or 1.8 lowers the median position error "
       "(the thesis gives about a fifth)", "ch:resdis:s:hyperparamtune", "eq:lossterm", "2.2-hyperparameters"),
    _C("benchmark-indoor", "on the indoor scenes the proposed loss lowers PoseNet's median errors (the abstract: "
       "by up to about a tenth in position and three percent in rotation, the University averages)",
       "ch:resdis:s:poseregbenchmark", "tab:benchresults2", "2.3-benchmark"),
    _C("benchmark-consistent", "scene by scene the proposed model stays as accurate as the PoseNet variants of its "
       "class, and better than default PoseNet on the University scenes in general",
       "ch:resdis:s:poseregbenchmark", "tab:benchresults2", "2.3-benchmark",
       "chapter 2.3 records no verdict on it yet"),
    _C("stairs", "on Stairs, whose repeated steps make localisation hard, the proposed model beats default PoseNet",
       "ch:resdis:s:poseregbenchmark", "tab:benchresults1", "2.3-benchmark",
       "chapter 2.3 records no verdict on it yet (and 7Scenes Stairs needs the real dataset)"),
    _C("cumhists", "on the indoor scenes the proposed model's position errors are below default PoseNet's over the "
       "whole cumulative distribution, the hardest frames included", "ch:resdis:s:poseregbenchmark", "tab:cumhists",
       "2.3-benchmark"),
    _C("cost-unchanged", "the geometric term leaves training time, inference time and memory as they are "
       "for default PoseNet", "ch:resdis:s:poseregbenchmark", "tab:benchresults1", "2.3-benchmark"),
    _C("spin-sigma", "while the robot turns on the spot, the regressed position stays nearly constant (σ_xz is "
       "small against the scene's extent)", "ch:resdis:s:simplepaths", "tab:simplepathstatsspin", "3.1-simple-paths"),
    _C("spin-yaw-bins", "over a turn on the spot the regressed yaw covers the whole circle, though not evenly",
       "ch:resdis:s:simplepaths", "tab:simplepathstatsspin", "3.1-simple-paths"),
    _C("line-fit", "along a straight drive the regressed positions lie close to a line and the regressed yaw "
       "barely varies", "ch:resdis:s:simplepaths", "tab:simplepathstatsline", "3.1-simple-paths"),
    _C("compound-speed", "along compound paths the regressed poses never jump faster than the robot can move or turn",
       "ch:resdis:s:advancedpaths", "tab:turtlebotadv", "3.2-compound-paths"),
    _C("compound-on-average", "along compound paths the regressed poses are right on average",
       "ch:resdis:s:advancedpaths", "tab:turtlebotadv", "3.2-compound-paths"),
    _C("point-to-point", "a shortest-path planner on a floor map from the photogrammetry, with the network as "
       "its localiser, drives the robot from point to point", "ch:resdis:s:advancedpaths", "tab:turtlebotadv",
       "3.2-compound-paths"),
    _C("floor-map", "the floor map the robot plans on can be generated automatically from the photogrammetry "
       "results", "ch:resdis:s:advancedpaths", "fig:floormap", "3.3-video-to-robot"),
    _C("render-compare", "rendering views around the network's estimate and keeping the most similar one refines "
       "the estimate — proposed as future work, not tried in the thesis", "ch:conc", "",
       "4.1-refinement"),
)
_BY_ID = {c.id: c for c in CLAIMS}


def claim(claim_id: str) -> Claim:
    """The :data:`CLAIMS` entry ``claim_id``."""
    try:
        return _BY_ID[claim_id]
    except KeyError:
        raise KeyError(f"no thesis claim {claim_id!r}; the claims are {', '.join(_BY_ID)}") from None


@dataclass(frozen=True)
class Verdict:
    """A chapter's conclusion on one claim: ``status`` (one of :data:`STATUSES`), ``why`` (the
    rule that gave it, in a few words), ``evidence`` (Markdown: the run's numbers), with the
    claim's ``claim_id``, ``section`` and ``label`` (:data:`CLAIMS`), and the ``chapter`` and
    ``profile`` it ran at (filled in by :func:`read_chapter` where the function left them empty).

    It displays in a notebook as Markdown (:attr:`markdown`) and carries itself as JSON under
    :data:`MIME`; ``str()`` and ``in`` read its Markdown."""

    claim: str
    status: str
    evidence: str = ""
    why: str = ""
    claim_id: str = ""
    section: str = ""
    label: str = ""
    chapter: str = ""
    profile: str = ""
    extra: dict[str, Any] = field(default_factory=dict)  # numbers a reader may want (JSON values)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"verdict status {self.status!r} is not one of {', '.join(STATUSES)}")

    @classmethod
    def of(cls, claim_id: str, status: str, evidence: str = "", why: str = "", **kw: Any) -> Verdict:
        """A verdict on the :data:`CLAIMS` entry ``claim_id`` (its words, section, label and chapter)."""
        c = claim(claim_id)
        return cls(claim=c.claim, status=status, evidence=evidence, why=why, claim_id=c.id,
                   section=c.section, label=c.label, chapter=kw.pop("chapter", c.chapter), **kw)

    @classmethod
    def about(cls, claim_or_id: str, status: str, evidence: str = "", why: str = "", **kw: Any) -> Verdict:
        """:meth:`of` when ``claim_or_id`` is a claim id of :data:`CLAIMS`, else a verdict on that
        claim text (with no id)."""
        if claim_or_id in _BY_ID:
            return cls.of(claim_or_id, status, evidence, why, **kw)
        return cls(claim=claim_or_id, status=status, evidence=evidence, why=why, **kw)

    @property
    def where(self) -> str:
        """The claim's place in the thesis: ``section``, ``label``."""
        return ", ".join(f"`{x}`" if ":" in x and " " not in x else x for x in (self.section, self.label) if x)

    @property
    def sentence(self) -> str:
        """One sentence: the claim, its status and why."""
        where = f" ({self.where})" if self.where else ""
        why = f" ({self.why})" if self.why else ""
        here = "" if self.status.endswith("here") else " here"
        return f"The thesis' claim that {self.claim}{where} is **{self.status}**{here}{why}."

    @property
    def markdown(self) -> str:
        """:attr:`sentence`, then the evidence."""
        return self.sentence + (f"\n\n{self.evidence}" if self.evidence else "")

    def to_dict(self) -> dict[str, Any]:
        """The record as JSON values (a NaN or infinity becomes ``None``: the kernel's messages
        are strict JSON)."""
        return _json_safe(asdict(self))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Verdict:
        """The record of :meth:`to_dict` (unknown keys ignored: records of a later version)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})

    def _repr_mimebundle_(self, include: Any = None, exclude: Any = None) -> dict[str, Any]:
        return {"text/markdown": self.markdown, MIME: self.to_dict()}

    def __str__(self) -> str:
        return self.markdown

    def __contains__(self, text: str) -> bool:
        return text in self.markdown


def _json_safe(value: Any) -> Any:
    import math

    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):  # a numpy scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def show(*records: Verdict | Iterable[Verdict] | str | None) -> None:
    """Display each record (lists are flattened, None skipped); a string is shown as Markdown
    (a chapter's descriptive sentences beside its verdicts)."""
    from IPython.display import Markdown, display

    for r in records:
        if r is None:
            continue
        if isinstance(r, Verdict):
            display(r)
        elif isinstance(r, str):
            if r:
                display(Markdown(r))
        else:
            show(*r)


def combine(statuses: Iterable[str]) -> str:
    """One status from several records on the same claim: the decisive ones (confirmed,
    refuted) when they agree, ``inconclusive`` when they disagree or none is decisive, ``not
    tested here`` when no record tested it."""
    statuses = list(statuses)
    decisive = {s for s in statuses if s in ("confirmed", "refuted")}
    if len(decisive) == 1:
        return decisive.pop()
    if decisive or "inconclusive" in statuses:
        return "inconclusive"
    return "not tested here"


def read_chapter(path: str | Path) -> list[Verdict]:
    """The verdict records an executed notebook displayed, in cell order; each record's
    ``chapter`` and ``profile`` default to the notebook's name and its papermill profile."""
    path = Path(path)
    try:
        nb = json.loads(path.read_text(encoding="utf-8"))
        cells = nb.get("cells", [])
        profile = str(nb.get("metadata", {}).get("geoloss", {}).get("parameters", {}).get("profile") or "")
    except (ValueError, AttributeError) as err:
        raise DataError(f"not an executed notebook ({type(err).__name__}: {str(err).splitlines()[0]})",
                        path=path) from None
    out = []
    for cell in cells:
        for output in cell.get("outputs", []) if cell.get("cell_type") == "code" else []:
            data = output.get("data", {}).get(MIME)
            if data is None:
                continue
            if isinstance(data, str):  # a writer that stored the JSON as text
                data = json.loads(data)
            try:
                record = Verdict.from_dict(data)
            except (TypeError, ValueError) as err:
                raise DataError(f"a verdict record that does not read: {err}", path=path) from None
            out.append(_with_defaults(record, chapter=path.stem, profile=profile))
    return out


def _with_defaults(record: Verdict, **defaults: str) -> Verdict:
    from dataclasses import replace

    return replace(record, **{k: v for k, v in defaults.items() if not getattr(record, k)})


def read_chapters(folder: str | Path | None = None) -> tuple[list[Verdict], dict[str, str]]:
    """Every verdict record of the executed chapters in ``folder`` (default
    ``$GEOLOSS_CHAPTERS``, which ``geoloss book`` sets, else ``book/chapters``), and the executed
    chapters' profiles ``{chapter: profile}``. A notebook that reads the other chapters (the
    results chapter) is skipped."""
    if folder is None:
        env = os.environ.get("GEOLOSS_CHAPTERS")
        if env:
            folder = env
        else:  # the book's layout (geoloss.book), without importing a module above this one
            from geoloss.paths import project_root

            root = project_root()
            if root is None:
                raise DataError("no executed chapters: not a source checkout of geoloss and "
                                "GEOLOSS_CHAPTERS is not set")
            folder = root / "book" / "chapters"
    records: list[Verdict] = []
    executed: dict[str, str] = {}
    for path in sorted(Path(folder).glob("*.ipynb")):
        try:
            meta = json.loads(path.read_text(encoding="utf-8")).get("metadata", {}).get("geoloss", {})
        except ValueError as err:
            raise DataError(f"not an executed notebook ({err})", path=path) from None
        # the executed copy's metadata is the book's (key, parameters): the results chapter by name
        if meta.get("reads_chapters") or path.stem == "results":
            continue
        executed[path.stem] = str(meta.get("parameters", {}).get("profile") or "")
        records.extend(read_chapter(path))
    return records, executed


def claims_table(records: Iterable[Verdict], executed: Mapping[str, str]) -> pd.DataFrame:
    """Every claim of :data:`CLAIMS` with its status from ``records`` (:func:`combine` over the
    records on it), why, the chapter and profile that gave it; then any record on a claim that
    is not in the list. ``executed``: ``{chapter: profile}`` of the executed chapters."""
    import pandas as pd

    records = list(records)
    rows = []
    for c in CLAIMS:
        mine = [r for r in records if r.claim_id == c.id]
        if mine:
            status = combine(r.status for r in mine)
            why = "; ".join(dict.fromkeys(r.why for r in mine if r.why))
            chapters = ", ".join(dict.fromkeys(r.chapter for r in mine))
            profiles = ", ".join(dict.fromkeys(r.profile for r in mine if r.profile))
        else:
            status, chapters = "not tested here", c.chapter
            profiles = executed.get(c.chapter, "")
            why = (c.untested if c.untested and c.chapter in executed else
                   f"no record from chapter {c.chapter} at profile {profiles}" if c.chapter in executed
                   else f"chapter {c.chapter} was not executed in this build")
        rows.append({"claim": c.id, "status": status, "why": why, "section": c.section, "label": c.label,
                     "chapter": chapters, "profile": profiles, "records": len(mine), "thesis_claim": c.claim})
    for r in records:
        if not r.claim_id or r.claim_id not in _BY_ID:
            rows.append({"claim": r.claim_id or "(unlisted)", "status": r.status, "why": r.why, "section": r.section,
                         "label": r.label, "chapter": r.chapter, "profile": r.profile, "records": 1,
                         "thesis_claim": r.claim})
    return pd.DataFrame(rows)


def claims_markdown(records: Iterable[Verdict], executed: Mapping[str, str]) -> str:
    """Claim by claim: the claim, where the thesis makes it, and each record's verdict and
    evidence (or why it is not tested here)."""
    records = list(records)
    table = claims_table(records, executed)
    blocks = []
    for row in table.itertuples(index=False):
        where = ", ".join(f"`{x}`" for x in (row.section, row.label) if x)
        head = f"### {row.claim}: **{row.status}**\n\n*{row.thesis_claim}* ({where})"
        mine = [r for r in records if (r.claim_id or "(unlisted)") == row.claim]
        if not mine:
            blocks.append(f"{head}\n\nNot tested here: {row.why}.")
            continue
        body = [f"- *{r.chapter}* at `{r.profile or '?'}`: **{r.status}**" + (f" ({r.why})" if r.why else "")
                + (f". {' '.join(r.evidence.split())}" if r.evidence else "") for r in mine]
        blocks.append(head + "\n\n" + "\n".join(body))
    return "\n\n".join(blocks)
