"""The identity a resumable run writes into its checkpoints, and who may continue one."""

import pytest

from tarp_core.checkpoint_identity import check_identity, config_hash, identity, owner_to_resume
from tarp_core.errors import BadInput
from tarp_core.store import Store


def test_identity_names_the_store_the_run_and_the_config(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'a.db'}")
    mine = identity(store, 3, {"lr": 1e-4, "threads": 2})
    assert mine == {"store": store.uid, "run_id": 3, "config_hash": config_hash({"lr": 1e-4})}
    assert identity(store, 3, {"lr": 1e-4, "threads": 1}) == mine  # torch threads change nothing computed
    check_identity(mine, identity(store, 3, {"lr": 1e-4}), "ckpt")
    for saved, why in ((None, "carries no run identity"), ({**mine, "run_id": 4}, "belongs to run 4 of store"),
                       ({**mine, "store": "0" * 32}, "belongs to run 3 of store 00000000"),
                       ({**mine, "config_hash": "x"}, "with another config")):
        with pytest.raises(BadInput, match=why) as err:
            check_identity(saved, mine, "ckpt")
        assert str(err.value).startswith("ckpt ") and "\n" not in str(err.value)


def test_only_an_unfinished_run_of_this_store_with_this_config_is_resumed(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'a.db'}")
    config = {"lr": 1e-4}
    assert owner_to_resume(store, None, config, "ckpt", "pretrain") is None  # nothing saved: a new run

    live = store.start_run("pretrain", config=config)
    with pytest.raises(BadInput, match="which is running now"):
        owner_to_resume(store, identity(store, live.id, config), config, "ckpt", "pretrain")
    live.finish("interrupted")
    assert owner_to_resume(store, identity(store, live.id, config), config, "ckpt", "pretrain") == live.id
    with pytest.raises(BadInput, match="pretrain run 1, which expert runs cannot continue"):
        owner_to_resume(store, identity(store, live.id, config), config, "ckpt", "expert")
    with pytest.raises(BadInput, match="with another config"):
        owner_to_resume(store, identity(store, live.id, config), {"lr": 1.0}, "ckpt", "pretrain")

    done = store.start_run("pretrain", config=config)
    done.finish("completed")
    with pytest.raises(BadInput, match="which completed"):
        owner_to_resume(store, identity(store, done.id, config), config, "ckpt", "pretrain")
    other = Store(f"sqlite:///{tmp_path / 'b.db'}")
    with pytest.raises(BadInput, match="not of this store"):
        owner_to_resume(other, identity(store, live.id, config), config, "ckpt", "pretrain")
    with pytest.raises(BadInput, match="no identity"):
        owner_to_resume(store, {}, config, "ckpt", "pretrain")
