// When each label first appears in the page (epoch ms, by its data-label-key): run
// before the page's own scripts (Playwright's add_init_script) by the live page's
// browser tests and benchmarks/bench_web_live.py.
window.__labelTimes = {};
new MutationObserver((records) => {
  const now = Date.now();
  for (const record of records) {
    for (const node of record.addedNodes) {
      if (node.nodeType !== 1) continue;
      const found = node.matches("[data-label-key]") ? [node] : [];
      found.push(...node.querySelectorAll("[data-label-key]"));
      for (const el of found) {
        const key = el.dataset.labelKey;
        if (!(key in window.__labelTimes)) window.__labelTimes[key] = now;
      }
    }
  }
}).observe(document, {childList: true, subtree: true});
