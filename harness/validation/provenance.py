"""What the validation report was made from: the git commit (and whether the working tree had
uncommitted changes) and the FMUs, with paths relative to the repository, so the evidence can
be matched to the V&V report of the same tool version."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from harness.validation.common import timed
from reports.html import Row, Section


def check_provenance(paths: Mapping[str, Path]) -> Section:
    from harness.inputs import sha256_file
    from harness.scenario.runner import _git, repo_relative

    git = _git()
    commit = git.get("commit")
    dirty = git.get("dirty")
    state = ("working tree clean" if dirty is False else "uncommitted changes in the working "
             "tree: the validated tool is this commit plus those changes" if dirty else
             "working tree state unknown")
    row = timed(Row(id="PROV-GIT", text="Git commit of the validated tool recorded",
                    measured=commit or "—", limit="recorded",
                    status="pass" if commit else "n/a",
                    reason="" if commit else "not a git checkout (or git missing): the tool "
                                             "version cannot be traced to a commit",
                    evidence=state))
    trace = [("git commit", commit or "not recorded"),
             ("git dirty (uncommitted changes)", {True: "yes", False: "no"}.get(dirty,
                                                                                 "unknown"))]
    for name, p in paths.items():
        trace += [(f"{name}.fmu", repo_relative(p)), (f"{name}.fmu SHA-256", sha256_file(p))]
    return Section(anchor="provenance", title="Provenance", rows=[row],
                   trace=[("Tool version and FMUs", trace)],
                   description="The commit and FMUs this validation ran on (paths relative to "
                               "the repository).")
