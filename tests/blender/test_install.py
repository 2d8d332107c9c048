"""The built extension zip installs, enables, disables and re-enables cleanly."""


def test_install_enable_disable(scenario):
    r = scenario("install")
    ops = {"add_cloud", "add_primitive", "add_perturbation", "remove_perturbation",
           "select_perturbation", "export_scene", "import_scene", "setup_compositing",
           "update_proxy"}
    assert r["first"]["enabled"] and set(r["first"]["ops"]) == ops
    assert r["first"]["engine"] and r["first"]["object_props"] and r["first"]["scene_props"]
    assert r["compat"] is True and r["compat_after_disable"] is False
    d = r["disabled"]
    assert not d["enabled"] and not d["ops"] and not d["engine"] and not d["object_props"]
    for key in ("again", "third"):
        assert r[key] == r["first"], key
    assert r["package"] == "bl_ext.user_default.functional_clouds"
    assert "/extensions/user_default/functional_clouds/" in r["file"].replace("\\", "/")
    # (Blender itself sets bl_info on extension modules from the manifest)
