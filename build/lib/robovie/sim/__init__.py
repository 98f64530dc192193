"""Simulated Robovie-X: VS-IX001 model, kinematic body, scenarios, board, socket server
and pyusb backends (issue 3). Pure cores; only ``server`` and ``usb_backend`` do I/O."""
