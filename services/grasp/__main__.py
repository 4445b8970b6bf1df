from runtime.service import refuse_bad_settings

from .settings import Settings

refuse_bad_settings("grasp", Settings)   # before the service's imports (torch or scikit-learn)

from .service import main  # noqa: E402

main()
