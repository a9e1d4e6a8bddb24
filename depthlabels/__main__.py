"""``python -m depthlabels``: the ``depthlabels`` command line (:mod:`depthlabels.cli.main`)."""

from depthlabels.cli.main import main

if __name__ == "__main__":
    main()
