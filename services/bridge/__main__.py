from services.bridge.node import main

if __name__ == "__main__":
    main()
