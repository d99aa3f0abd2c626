"""The shipped studies (``*.toml``), installed as ``gustctl.studies``; see :mod:`gustctl.study.catalog`."""
