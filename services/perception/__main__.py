from common import early_stop

early_stop.install()  # a stop while the imports below run exits 0 (common/early_stop.py)

from services.perception.node import main  # noqa: E402

if __name__ == "__main__":
    main()
