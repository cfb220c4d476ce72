"""tarp's command-line front end (typer + rich). No algorithms live here."""
