"""sfc_pid_controller: an example controller for the sfc loop (copy it: ``sfc new-controller NAME``)."""
