from sitl_mock.cli import main; import sys; sys.exit(main())
