"""sfc_pytest: the pytest plugin of sfc (fixtures sfc_graph and sfc_plant; see sfc_pytest.plugin)."""
