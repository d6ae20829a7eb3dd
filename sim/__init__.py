"""The MuJoCo plant, mission files, closed-loop flights and the ``qpmpc`` command line."""
