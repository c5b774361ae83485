"""simulate: write a simulated campaign's raw sensor files and its ground truth (simulator).

Raw files go to ``results/<site>/raw/`` (what a robot would bring home), ground truth to
``results/<site>/truth/`` (read only by the evaluate stage).
"""

import argparse
from pathlib import Path

from simulator.simulate import simulate_campaign
from scanflow.config import load_site
from scanflow.errors import ScanflowError
from scanflow.stage import main


def simulate(simulation: dict, raw_dir: str, truth_dir: str, expected: list[str] | None = None, workers: int = 1) -> None:
    """Run the simulation in ``workers`` processes; ``expected`` (the rule's outputs) must all exist afterwards.
    ``simulation["earlier"]``, when there: the site config's ``earlier`` (a later epoch's earlier campaign)."""
    simulation = dict(simulation)
    earlier = simulation.pop("earlier", None)
    try:
        simulate_campaign(simulation, raw_dir, truth_dir, workers=workers, earlier=earlier)
    except ValueError as e:  # a scenario that cannot be built (position in a wall, no route, ...)
        raise ScanflowError(None, "simulation", str(e)) from None
    missing = [p for p in expected or [] if not Path(p).exists()]
    if missing:
        raise ScanflowError(missing[0], None, f"the simulator did not write this declared output ({len(missing)} missing)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stages/simulate.py", description=__doc__.splitlines()[0])
    p.add_argument("site_config", help="config/sites/<site>.yaml with a simulation block")
    p.add_argument("--raw-dir", required=True)
    p.add_argument("--truth-dir", required=True)
    p.add_argument("--workers", type=int, default=1, help="processes for scans and photos")
    return p


def _from_cli(kwargs: dict) -> dict:
    config = load_site(kwargs.pop("site_config"))
    if "simulation" not in config:
        raise SystemExit("stages/simulate.py: the site config has no simulation block")
    simulation = dict(config["simulation"], **({"earlier": config["earlier"]} if "earlier" in config else {}))
    return dict(kwargs, simulation=simulation)


def _from_snakemake(smk) -> dict:
    return dict(simulation=smk.params.simulation, raw_dir=smk.params.raw_dir, truth_dir=smk.params.truth_dir, expected=list(smk.output), workers=smk.threads)


if __name__ == "__main__":
    main("simulate", simulate, build_parser, _from_cli, _from_snakemake, ("expected",), globals().get("snakemake"))
