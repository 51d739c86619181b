use caql::model::{import, map::Map, navigation, pomdp::Pomdp};
fn main() {
    for f in std::env::args().skip(1) {
        let p = Pomdp::read(std::path::Path::new(&f)).unwrap();
        let mut m = import::import(&p).unwrap();
        m.name = f.clone();
        let g = navigation::file_model(&m);
        println!("{f}: cells {} links {} {:?} doors {}", m.cells, m.links.len(), navigation::max_difference(&p, &g), m.links.iter().filter(|l| l.kind == caql::model::map::Side::Door).count());
        let t = m.to_text("x");
        let m2 = Map::parse(&t, std::path::Path::new("x")).unwrap();
        assert_eq!(m2.to_text("x"), t);
    }
}
