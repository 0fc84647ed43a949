"""The ``liqdem`` command line: thin click commands over :mod:`liqdem.api`.

Data go to stdout (``--format table|csv|json``), messages and progress to stderr. Exit codes:
0 success, 1 the run failed (e.g. diverged or an unreachable target), 2 bad input.
Heavy imports (numba) happen inside the commands so that ``liqdem --help`` is instant.
"""

from __future__ import annotations

import json
import sys

import click

from . import __version__
from .config import ConfigError

FORMATS = click.Choice(["table", "csv", "json"])


class BadInput(click.ClickException):
    exit_code = 2

    def show(self, file=None):
        click.echo(f"error: {self.message}", err=True)


class RunFailed(click.ClickException):
    exit_code = 1

    def show(self, file=None):
        click.echo(f"failed: {self.message}", err=True)


def _config(config_file, sets, **cli_values):
    """Defaults < --config file < --set < explicit options."""
    from .config import load, parse_set

    overrides = parse_set(sets)
    for key, value in cli_values.items():
        if value is not None:
            overrides[key] = value
    return load(config_file, overrides)


def emit(rows: list[dict], fmt: str, title: str | None = None) -> None:
    """Print a small table of results on stdout."""
    if fmt == "json":
        click.echo(json.dumps(rows if len(rows) != 1 else rows[0], indent=2, default=float))
        return
    if fmt == "csv":
        import csv

        keys = list(rows[0]) if rows else []
        writer = csv.DictWriter(sys.stdout, fieldnames=keys, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    keys = list(rows[0]) if rows else []
    if len(rows) == 1:  # one record: a quantity / value column pair reads better
        table.add_column("quantity")
        table.add_column("value", justify="right")
        for k in keys:
            table.add_row(k, _fmt(rows[0][k]))
        Console().print(table)
        return
    for k in keys:
        table.add_column(k)
    for row in rows:
        table.add_row(*[_fmt(row[k]) for k in keys])
    Console().print(table)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _guard(fn, *args, **kwargs):
    """Run an API call, mapping its exceptions to exit codes."""
    from .dem.engine import SimulationDiverged
    from .protocols.prepare import PreparationError
    from .psd import GradingError

    try:
        return fn(*args, **kwargs)
    except (ConfigError, GradingError) as exc:
        raise BadInput(str(exc)) from None
    except (PreparationError, SimulationDiverged) as exc:
        raise RunFailed(str(exc)) from None


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="liqdem")
def main():
    """liqdem: cyclic undrained triaxial tests of sand by DEM, and the degradation laws
    derived from them.

    Strains are in percent, pressures in kPa, sizes in mm. Every command that makes something
    writes a run directory (run.toml + CSV tables).
    """


def _sample_progress(stage, st):
    return (f"[sample] {stage:<24} step {st['steps']:>9,d}  p {st['p'] / 1e3:8.2f} kPa  "
            f"e {st['e']:.4f}  unbalanced {st['unbalanced']:.4f}  Z {st['coordination']:.2f}")


@main.command()
@click.option("--pressure", type=float, help="confining pressure, kPa [100]")
@click.option("--void-ratio", type=float, help="target void ratio [0.608]")
@click.option("--particles", type=int, help="number of spheres [3000]")
@click.option("--seed", type=int, help="random seed [1]")
@click.option("--grading", help="'ottawa-f65' or a CSV (diameter_mm, passing_pct)")
@click.option("--friction", type=float, help="test friction angle, degrees [17]")
@click.option("-o", "--output", required=True, type=click.Path(), help="run directory to write")
@click.option("--config", "config_file", type=click.Path(), help="TOML file with any parameter")
@click.option("--set", "sets", multiple=True, metavar="SECTION.KEY=VALUE", help="override a key")
@click.option("--force", is_flag=True, help="replace an existing run directory")
@click.option("--format", "fmt", type=FORMATS, default="table", show_default=True)
@click.option("-q", "--quiet", is_flag=True, help="no progress on stderr")
def sample(pressure, void_ratio, particles, seed, grading, friction, output, config_file, sets,
           force, fmt, quiet):
    """Prepare a periodic-cell specimen at a pressure and void ratio (paper, section 2.3)."""
    cfg = _guard(_config, config_file, sets, **{
        "sample.pressure_kPa": pressure, "sample.void_ratio": void_ratio,
        "sample.particles": particles, "sample.seed": seed, "sample.grading": grading,
        "material.friction_deg": friction,
    })
    from . import api
    from .progress import Reporter

    with Reporter(_sample_progress, quiet=quiet) as rep:
        run = _guard(api.sample, cfg, output, force=force, progress=rep)
    s = run.read()["summary"]
    row = {
        "run": str(run.path), "p_kPa": s["p_kPa"], "sxx_kPa": s["sigma_kPa"][0],
        "syy_kPa": s["sigma_kPa"][1], "szz_kPa": s["sigma_kPa"][2], "void_ratio": s["void_ratio"],
        "coordination": s["coordination"], "unbalanced": s["unbalanced"], "dt_s": s["dt_s"],
        "steps": s["steps"], "wall_s": s["wall_s"],
        "particle_steps_per_s": s["particle_steps_per_s"],
    }
    if "warning" in s:
        click.echo(f"warning: {s['warning']}", err=True)
    emit([row], fmt, title="specimen")


if __name__ == "__main__":  # pragma: no cover
    main()
