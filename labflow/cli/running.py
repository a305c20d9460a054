"""Commands that run recipes: recipes, run, demo."""

from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from labflow.cli.common import DEFAULT_STORE, JsonOpt, StoreOpt, app, print_json, run_and_print


@app.command()
def recipes(as_json: JsonOpt = False) -> None:
    """List the recipes `labflow run` knows, with their parameters and defaults (SI units, as named).

    Example: labflow recipes --json
    """
    import dataclasses

    from labflow.recipes._runtime.registry import load_recipe, recipe_names, summary

    def default(f: dataclasses.Field) -> Any:
        if f.default is not dataclasses.MISSING:
            return list(f.default) if isinstance(f.default, tuple) else f.default
        if f.default_factory is not dataclasses.MISSING:
            return f.default_factory()
        return dataclasses.MISSING

    params = {name: {f.name: default(f) for f in dataclasses.fields(load_recipe(name).Params)}
              for name in recipe_names()}
    if as_json:
        print_json({name: {"summary": summary(name), "params": {
            k: (None if v is dataclasses.MISSING else v) for k, v in params[name].items()}}
            for name in recipe_names()})
        return
    for name in recipe_names():
        typer.echo(f"{name}  {summary(name)}")
        for key, value in params[name].items():
            typer.echo(f"    {key} (required)" if value is dataclasses.MISSING else f"    {key} = {value!r}")


@app.command()
def run(recipe_file: Annotated[Path, typer.Argument(help="Recipe TOML file.")],
        store: StoreOpt = DEFAULT_STORE,
        set_: Annotated[Optional[list[str]], typer.Option(
            "--set", metavar="KEY=VALUE", help="Override a parameter: KEY=VALUE (TOML value). Repeatable.")
                        ] = None,
        as_json: JsonOpt = False) -> None:
    """Run a recipe file and record the run (parameters: defaults, then file, then --set).

    Example: labflow run recipes/fresnel_lens.toml --set focal_length_m=0.05
    """
    from labflow.recipes._runtime.params import parse_overrides
    from labflow.recipes._runtime.runner import load_recipe_file

    name, params = load_recipe_file(recipe_file)
    run_and_print(store, name, params, parse_overrides(set_ or []), as_json=as_json)


@app.command()
def demo(store: Annotated[Optional[Path], typer.Option(
            "--store", help="New (or empty) folder to make the demo store in; its input files, report and "
            "bundle go in its demo/ folder (default: a new labflow-demo-* folder).")] = None,
         as_json: JsonOpt = False) -> None:
    """Run the lab's whole loop on synthesised data in a new store, and write a report.

    Progress, and every record and file written, goes to stderr; the paths (or --json) to stdout.

    Example: labflow demo --store /tmp/labflow-demo
    """
    from labflow.demo import run_demo

    result = run_demo(store, echo=lambda line: typer.echo(line, err=True))
    if as_json:
        print_json(result)
    else:
        typer.echo(f"store:  {result['store']}\nreport: {result['report']}\nbundle: {result['bundle']}")


