use faultflow_host::reference::*;
fn main() {
    for (name, text) in BUNDLED {
        let f = ReferenceFile::parse(text, name).unwrap();
        for prec in [0, 1] {
            let r = if prec == 0 {
                check_file::<f64>(&f, name).unwrap()
            } else {
                check_file::<f32>(&f, name).unwrap()
            };
            for (c, e) in &r.cases {
                println!("{name} {prec} {c} {e:?}");
            }
        }
    }
}
