# ruff: noqa: E501  (embedded HTML/JavaScript)
"""The REST demo's single web page: tick attributes and see sampled faces; pick a sample scene and see its modes.

Plain HTML + JavaScript over the JSON endpoints (no build step, no external assets). `?autorun=1` samples faces and
predicts the first scene on load and sets `data-state` on <body> to "done" (or "error: ...") when both finished:
the headless-browser test reads that.
"""

PAGE_HTML = r"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>cuae-serve demo</title>
<style>
 body{font-family:sans-serif;margin:1em;max-width:1100px} h2{margin-top:1.2em}
 #attrs{columns:4;font-size:12px} #faces img{width:96px;height:96px;image-rendering:pixelated;margin:2px;border:1px solid #ccc}
 canvas{border:1px solid #999;background:#fafafa} table{border-collapse:collapse;font-size:13px}
 td,th{border:1px solid #ccc;padding:2px 6px} .err{color:#b00}
</style></head>
<body data-state="loading">
<h1>cuae-serve</h1>
<p id="info">loading model info...</p>
<h2>Faces by attributes</h2>
<div id="attrs"></div>
<p>samples <input id="n" type="number" value="6" min="1" max="16">
 method <select id="method"></select> seed <input id="seed" type="number" value="0" min="0">
 <button id="sample">Sample faces</button></p>
<div id="faces"></div><p id="face-msg"></p>
<h2>Trajectory modes</h2>
<p>scene <select id="scene"></select> <button id="predict">Predict</button> <span id="traj-msg"></span></p>
<canvas id="map" width="700" height="500"></canvas>
<table id="modes"><thead><tr><th>agent</th><th>mode</th><th>probability</th><th>final x, y (m)</th></tr></thead><tbody></tbody></table>
<script>
const COLORS=["#e41a1c","#377eb8","#4daf4a","#984ea3","#ff7f00","#a65628","#f781bf","#999999"];
const LINE={solid:"#444",dashed:"#888",virtual:"#ccc",road_border:"#000",stop_line:"#c00",crosswalk:"#08c",other:"#bbb"};
let imageInfo=null, state={faces:false,traj:false,errors:[]};
function finish(){ if(state.errors.length) document.body.dataset.state="error: "+state.errors.join("; ");
  else if(state.faces&&state.traj) document.body.dataset.state="done"; }
async function api(path, body){
  const r=await fetch(path, body?{method:"POST",headers:{"content-type":"application/json"},body:JSON.stringify(body)}:{});
  const j=await r.json(); if(!r.ok) throw new Error(r.status+": "+JSON.stringify(j.detail||j)); return j; }
async function loadInfo(){
  const msgs=[];
  try{ const t=await api("/v1/trajectory/info"); msgs.push("trajectories: "+(t.loaded?t.model.name+" "+t.model.bundle_hash+" ("+t.latent_method+", "+t.inference+", "+t.num_modes+" modes)":"not loaded")); }catch(e){msgs.push("trajectories: "+e.message);}
  try{ imageInfo=await api("/v1/image/info"); msgs.push("images: "+(imageInfo.loaded?imageInfo.model.name+" "+imageInfo.model.bundle_hash:"not loaded"));
    const box=document.getElementById("attrs");
    (imageInfo.attribute_names||[]).forEach((n,i)=>{const l=document.createElement("label");
      l.innerHTML='<input type="checkbox" value="'+n+'"'+(["Smiling","Black_Hair"].includes(n)?" checked":"")+'> '+n; box.appendChild(l); box.appendChild(document.createElement("br"));});
    const sel=document.getElementById("method"); (imageInfo.image_methods||[]).forEach(m=>{const o=document.createElement("option");o.value=m;o.textContent=m;sel.appendChild(o);});
  }catch(e){msgs.push("images: "+e.message);}
  document.getElementById("info").textContent=msgs.join(" | ");
}
async function sampleFaces(){
  const names=[...document.querySelectorAll("#attrs input:checked")].map(x=>x.value);
  const body={names:{names:names},num_samples:parseInt(document.getElementById("n").value),method:document.getElementById("method").value,seed:parseInt(document.getElementById("seed").value)};
  const box=document.getElementById("faces"); box.innerHTML="";
  try{ const r=await api("/v1/image/predict",body);
    r.images_png.forEach(b=>{const im=document.createElement("img"); im.className="face"; im.src="data:image/png;base64,"+b; box.appendChild(im);});
    document.getElementById("face-msg").textContent=r.images_png.length+" samples, method "+r.method+", compute "+(r.timing.compute_us/1000).toFixed(1)+" ms";
    state.faces=true;
  }catch(e){document.getElementById("face-msg").innerHTML='<span class="err">'+e.message+'</span>'; state.errors.push("faces "+e.message);}
  finish();
}
let scenes=[];
async function loadScenes(){
  try{ scenes=await api("/v1/demo/scenes"); }catch(e){ scenes=[]; }
  const sel=document.getElementById("scene");
  scenes.forEach((s,i)=>{const o=document.createElement("option");o.value=i;o.textContent=s.title;sel.appendChild(o);});
  if(!scenes.length){document.getElementById("traj-msg").textContent="no sample scenes configured"; state.traj=true;}
}
function draw(scene, polylines, resp){
  const cv=document.getElementById("map"), g=cv.getContext("2d"); g.clearRect(0,0,cv.width,cv.height);
  const pts=[]; scene.agents.forEach(a=>a.states.forEach(s=>pts.push([s.x_m,s.y_m])));
  resp.agents.forEach(a=>a.modes.forEach(m=>m.points.forEach(p=>pts.push([p.x_m,p.y_m]))));
  let xs=pts.map(p=>p[0]), ys=pts.map(p=>p[1]); let x0=Math.min(...xs)-10,x1=Math.max(...xs)+10,y0=Math.min(...ys)-10,y1=Math.max(...ys)+10;
  const sc=Math.min(cv.width/(x1-x0), cv.height/(y1-y0)); const X=x=>(x-x0)*sc, Y=y=>cv.height-(y-y0)*sc;
  polylines.forEach(pl=>{g.strokeStyle=LINE[pl.type]||"#bbb"; g.lineWidth=1; g.beginPath(); pl.points.forEach((p,i)=>i?g.lineTo(X(p[0]),Y(p[1])):g.moveTo(X(p[0]),Y(p[1]))); g.stroke();});
  scene.agents.forEach(a=>{const s=[...a.states].sort((u,v)=>u.t_s-v.t_s); g.strokeStyle="#000"; g.lineWidth=2; g.beginPath();
    s.forEach((p,i)=>i?g.lineTo(X(p.x_m),Y(p.y_m)):g.moveTo(X(p.x_m),Y(p.y_m))); g.stroke(); const l=s[s.length-1]; g.fillStyle="#000"; g.fillRect(X(l.x_m)-3,Y(l.y_m)-3,6,6);});
  const tb=document.querySelector("#modes tbody"); tb.innerHTML="";
  resp.agents.forEach(a=>a.modes.forEach((m,k)=>{ g.strokeStyle=COLORS[k%COLORS.length]; g.globalAlpha=0.35+0.65*m.probability; g.lineWidth=1+6*m.probability;
    g.beginPath(); m.points.forEach((p,i)=>i?g.lineTo(X(p.x_m),Y(p.y_m)):g.moveTo(X(p.x_m),Y(p.y_m))); g.stroke(); g.globalAlpha=1;
    const last=m.points[m.points.length-1]; const tr=document.createElement("tr"); tr.className="mode";
    tr.innerHTML="<td>"+a.agent_id+"</td><td style='color:"+COLORS[k%COLORS.length]+"'>"+k+"</td><td>"+m.probability.toFixed(3)+"</td><td>"+last.x_m.toFixed(1)+", "+last.y_m.toFixed(1)+"</td>"; tb.appendChild(tr);}));
}
async function predict(){
  const i=parseInt(document.getElementById("scene").value||"0"); if(!scenes.length) return;
  try{ const d=await api("/v1/demo/scenes/"+i); const r=await api("/v1/trajectory/predict", d.request);
    draw(d.request.scene, d.polylines, r);
    document.getElementById("traj-msg").textContent=r.agents.length+" agents, method "+r.method+", batch "+r.timing.batch_size+", compute "+(r.timing.compute_us/1000).toFixed(1)+" ms";
    state.traj=true;
  }catch(e){document.getElementById("traj-msg").innerHTML='<span class="err">'+e.message+'</span>'; state.errors.push("trajectories "+e.message);}
  finish();
}
document.getElementById("sample").onclick=sampleFaces; document.getElementById("predict").onclick=predict;
(async()=>{ await loadInfo(); await loadScenes(); document.body.dataset.state="ready";
  if(new URLSearchParams(location.search).get("autorun")){ if(imageInfo&&imageInfo.loaded) await sampleFaces(); else state.faces=true; await predict(); finish(); } })();
</script></body></html>
"""
