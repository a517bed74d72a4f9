from rheobatch.cli import main


def run_cli(capsys, *args):
    """Run the command line in-process: (exit code, stdout, stderr)."""
    code = main(list(map(str, args)))
    cap = capsys.readouterr()
    return code, cap.out, cap.err
