"""The gallery's hooks (sphinx-gallery): where each example of examples/ writes, and
which of the files it wrote are its figures.

The scripts write under runs/ by default; built here, each gets its own folder in one
temporary directory (removed when the build's process exits), so the build leaves
nothing in the repository.  The figures are the PNG files an example wrote (the examples
save and close their figures, so matplotlib's own scraper would find none).
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

OUT = Path(tempfile.mkdtemp(prefix="hybrid-inverter-gallery-"))
atexit.register(shutil.rmtree, OUT, ignore_errors=True)


def example_argv(gallery_conf, script_vars) -> list[str]:
    """The command line (``sys.argv[1:]``) each example runs with: its folder(s) in OUT."""
    name = Path(script_vars["src_file"]).stem
    out = OUT / name
    if name == "read_store":  # STORE OUT_DIR: the store it makes first, then its figure
        return [str(out / "store"), str(out / "out")]
    return [str(out)]


def example_images(block, block_vars, gallery_conf) -> str:
    """The figures an example wrote (PNG files under its folder), as gallery images."""
    import matplotlib.pyplot as plt
    from sphinx_gallery.scrapers import figure_rst

    plt.close("all")
    out = OUT / Path(block_vars["src_file"]).stem
    found = sorted(out.rglob("*.png")) if out.is_dir() else []
    names = []
    for png, target in zip(found, block_vars["image_path_iterator"], strict=False):
        shutil.copyfile(png, target)
        names.append(target)
    for png in found:  # each shown once, after the block that wrote it
        png.unlink()
    return figure_rst(names, gallery_conf["src_dir"])


def titled(app, docname: str, source: list[str]) -> None:
    """An example's page with its docstring's first line as the page title.

    The examples' docstrings are written for a reader of the script: a one-line summary, an
    indented usage line, then prose.  sphinx-gallery wants an underlined title; this makes
    the summary the title and the usage line a shell block, without touching the scripts.
    """
    if not docname.startswith("gallery/") or docname == "gallery/index":
        return
    lines = source[0].split("\n")
    label = next((i for i, line in enumerate(lines) if line.startswith(".. _sphx_glr_")), None)
    if label is None:
        return
    first = next(i for i in range(label + 1, len(lines)) if lines[i].strip())
    if first + 1 < len(lines) and set(lines[first + 1].strip()) <= {"=", "-"} \
            and lines[first + 1].strip():
        return  # already titled
    title = lines[first].strip()
    lines[first:first + 1] = [title, "=" * len(title)]
    usage = first + 3  # the line after the title's blank line
    if usage < len(lines) and lines[usage].startswith("    ") and not lines[usage - 1].strip():
        lines[usage:usage] = [".. code-block:: bash", ""]
    source[0] = "\n".join(lines)


def setup(app):
    app.connect("source-read", titled)
    return {"version": "1", "parallel_read_safe": True}
