"""Every command's --help prints (argparse formats help strings with %: a stray one crashes it)."""
import pytest

import groundstation.cli as gs_cli
import onboard.cli as onboard_cli
import sim.cli as sim_cli


def _paths(commands: dict, prefix=()):
    for name, target in commands.items():
        if isinstance(target, dict):
            yield (*prefix, name)
            yield from _paths(target, (*prefix, name))
        else:
            yield (*prefix, name)


CASES = [(cli.main, path) for cli in (sim_cli, onboard_cli, gs_cli) for path in [(), *_paths(cli.COMMANDS)]]


@pytest.mark.parametrize("main, path", CASES, ids=[f"{m.__module__.split('.')[0]}:{' '.join(p) or '-'}" for m, p in CASES])
def test_that_every_command_prints_its_help(main, path, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*path, "--help"])
    assert exc.value.code == 0
    assert "usage:" in capsys.readouterr().out
