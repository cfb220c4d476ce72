from tarp_cli.main import app

app()
