from aceslam.cli.app import main

raise SystemExit(main())
