"""The sb_fragments integrator, used from scene XML by its type name."""

import numpy as np

XML = """<scene version="3.0.0">
  <integrator type="sb_fragments"><rgb name="background" value="0.25"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <sampler type="stratified"><integer name="sample_count" value="1"/>
      <boolean name="jitter" value="false"/></sampler>
    <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="32"/>
      <string name="pixel_format" value="rgb"/><rfilter type="box"/></film>
  </sensor>
  <shape type="rectangle">
    <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.4, 0.6"/></bsdf>
  </shape>
</scene>"""


def test_integrator_from_xml_writes_albedo_and_fragment_channels(variant, tmp_path):
    import mitsuba as mi

    from sb_mitsuba.render import plugins

    plugins.register()
    path = tmp_path / "s.xml"
    path.write_text(XML)
    scene = mi.load_file(str(path))
    img = np.array(mi.render(scene))
    assert img.shape == (32, 32, 3 + len(plugins.AOV_NAMES))
    cov = img[..., 5]
    assert set(np.unique(cov)) == {0.0, 1.0}
    hit = cov > 0.5
    # Unlit: exactly the reflectance on the rectangle, the background colour elsewhere.
    np.testing.assert_allclose(img[hit][:, :3], np.broadcast_to([0.2, 0.4, 0.6], (hit.sum(), 3)),
                               atol=1e-5)
    np.testing.assert_allclose(img[~hit][:, :3], 0.25, atol=1e-6)
    # The rectangle's UVs span [0, 1] and increase along x (u) and down the image (v).
    u, v = img[..., 3], img[..., 4]
    assert 0 <= u[hit].min() < 0.1 and 0.9 < u[hit].max() <= 1
    rows, cols = np.nonzero(hit)
    assert np.corrcoef(cols, u[hit])[0, 1] > 0.99
    assert abs(np.corrcoef(rows, v[hit])[0, 1]) > 0.99
    assert img[hit][:, 6].min() >= 1  # shape id: nonzero on hits
    assert img[~hit][:, 6].max() == 0
