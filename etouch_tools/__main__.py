from etouch_tools.cli import main

main()
