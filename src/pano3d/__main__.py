from pano3d.cli.main import main

raise SystemExit(main())
